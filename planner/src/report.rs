//! A plan as text, for people: the `knowmesh plan` command prints this.

use std::fmt::Write as _;

use ontology::map::Map;

use crate::{DriveCommand, Path};

/// Formats a plan as a small table: one row per edge with its estimated
/// cost, the total, then the drive commands.
///
/// ```text
/// plan P1 -> P4: 2 edges
///   P1 -> J2  est    4.2 s
///   J2 -> P4  est   12.3 s
///   total     est   16.5 s
/// drive: GO-0-3.00 GO-90-8.50
/// ```
///
/// Edges the map does not have (a path from another map) show as `?`.
pub fn format_plan(map: &Map, path: &Path, commands: &[DriveCommand]) -> String {
    let id = |n: u32| map.nodes().get(n as usize).map_or("?", |n| n.id.as_str());
    let ends = |e: u32| {
        map.edges()
            .get(e as usize)
            .map_or(("?", "?"), |_| map.edge_ids(e))
    };
    let mut out = String::new();
    let (from, to) = (path.nodes.first().copied(), path.nodes.last().copied());
    let (from, to) = (from.map_or("?", id), to.map_or("?", id));
    if path.edges.is_empty() {
        let _ = writeln!(out, "plan {from} -> {to}: already there, est 0.0 s");
        return out;
    }
    let n = path.edges.len();
    let _ = writeln!(
        out,
        "plan {from} -> {to}: {n} edge{}",
        if n == 1 { "" } else { "s" }
    );
    let rows: Vec<(String, f64)> = path
        .edges
        .iter()
        .zip(&path.edge_costs)
        .map(|(&e, &c)| {
            let (o, d) = ends(e);
            (format!("{o} -> {d}"), c)
        })
        .collect();
    let width = rows
        .iter()
        .map(|r| r.0.len())
        .max()
        .unwrap_or(0)
        .max("total".len());
    for (label, cost) in &rows {
        let _ = writeln!(out, "  {label:<width$}  est {cost:>8.1} s");
    }
    let _ = writeln!(out, "  {:<width$}  est {:>8.1} s", "total", path.total);
    let drive: Vec<String> = commands.iter().map(ToString::to_string).collect();
    let _ = writeln!(out, "drive: {}", drive.join(" "));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{drive_commands, Planner};
    use ontology::map::{EdgeSpec, Node, NodeKind};

    fn corner() -> Map {
        let node = |id: &str, x, y| Node {
            id: id.into(),
            x,
            y,
            kind: NodeKind::Junction,
            zone: None,
            region: None,
        };
        let edge = |o: &str, d: &str| EdgeSpec {
            origin: o.into(),
            dest: d.into(),
            length: None,
            zone: None,
            speed_limit: None,
            bidirectional: true,
        };
        Map::new(
            "corner",
            "test",
            vec![
                node("P1", 0.0, 0.0),
                node("J2", 3.0, 0.0),
                node("P4", 3.0, 8.5),
            ],
            vec![edge("P1", "J2"), edge("J2", "P4")],
        )
        .unwrap()
    }

    #[test]
    fn table_lists_edges_total_and_commands() {
        let map = corner();
        let mut planner = Planner::new(&map);
        let path = planner
            .dijkstra(0, 2, |e| map.edge(e).length * 1.4)
            .unwrap();
        let cmds = drive_commands(&map, &path, None);
        let text = format_plan(&map, &path, &cmds);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "plan P1 -> P4: 2 edges");
        assert!(
            lines[1].starts_with("  P1 -> J2")
                && lines[1].ends_with(&format!("est {:>8.1} s", 3.0 * 1.4)),
            "{text}"
        );
        assert!(lines[2].starts_with("  J2 -> P4"), "{text}");
        assert!(
            lines[3].contains("total") && lines[3].ends_with(&format!("{:>8.1} s", path.total)),
            "{text}"
        );
        assert_eq!(lines[4], format!("drive: {} {}", cmds[0], cmds[1]));
        assert_eq!(lines.len(), 5);
    }

    #[test]
    fn empty_plan_says_already_there() {
        let map = corner();
        let path = Planner::new(&map).dijkstra(1, 1, |_| 1.0).unwrap();
        assert_eq!(
            format_plan(&map, &path, &[]),
            "plan J2 -> J2: already there, est 0.0 s\n"
        );
    }
}
