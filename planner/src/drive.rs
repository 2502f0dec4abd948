//! From a path to the robot's low-level drive commands, `GO-<angle>-<distance>`,
//! as the paper's middle layer (L0.1) hands them to the wheel controller (L0.0).

use std::fmt;

use ontology::map::{EdgeIdx, Map};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::Path;

/// Turn by `angle_deg`, then drive `distance_m` straight ahead.
///
/// Angles are relative to the robot's current heading, in degrees, positive
/// counter-clockwise (a left turn) in the map frame (x right, y up), within
/// `(-180, 180]`. There is one command per edge, never merged with a
/// collinear neighbour: each edge's traversal is timed on its own and
/// becomes an observation for the ontology, so the lower layer must report
/// where one edge ends and the next begins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DriveCommand {
    pub angle_deg: f64,
    pub distance_m: f64,
    /// The map edge this command drives.
    pub edge: EdgeIdx,
}

impl fmt::Display for DriveCommand {
    /// `GO-<angle>-<distance>`: the angle rounded to a tenth of a degree,
    /// printed without decimals when whole (`GO-90-2.00`, `GO--45.5-1.41`);
    /// the distance in metres with two decimals.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // `+ 0.0` turns a rounded -0.0 into 0.0, so a straight run prints "GO-0-".
        let angle = (self.angle_deg * 10.0).round() / 10.0 + 0.0;
        if angle.fract() == 0.0 {
            write!(f, "GO-{angle:.0}-{:.2}", self.distance_m)
        } else {
            write!(f, "GO-{angle:.1}-{:.2}", self.distance_m)
        }
    }
}

/// Why a `GO-` command text was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DriveParseError {
    #[error("{0:?} is not a drive command: expected GO-<angle>-<distance>, e.g. GO--90-1.50")]
    Malformed(String),
}

/// Reads `GO-<angle>-<distance>` back into `(angle_deg, distance_m)`, as the
/// lower layer would. The angle may be negative (`GO--90-1.50`).
pub fn parse_go(text: &str) -> Result<(f64, f64), DriveParseError> {
    let bad = || DriveParseError::Malformed(text.to_string());
    let rest = text.trim().strip_prefix("GO-").ok_or_else(bad)?;
    // The distance is never negative, so the last '-' separates the two.
    let (angle, distance) = rest.rsplit_once('-').ok_or_else(bad)?;
    let angle: f64 = angle.parse().map_err(|_| bad())?;
    let distance: f64 = distance.parse().map_err(|_| bad())?;
    if !(angle.is_finite() && distance.is_finite() && distance >= 0.0) {
        return Err(bad());
    }
    Ok((angle, distance))
}

/// Turns a path into drive commands, one per edge.
///
/// `initial_heading_deg` is the robot's heading before the first edge
/// (degrees counter-clockwise from the map's x axis); `None` means the robot
/// already faces along the first edge, so its turn is 0. The distance is the
/// map's edge length (which may differ from the straight line between the
/// nodes); an edge whose nodes coincide keeps the heading (turn 0).
///
/// `path` must come from a planner built on `map`: the commands stop at the
/// first edge index the map does not have.
pub fn drive_commands(
    map: &Map,
    path: &Path,
    initial_heading_deg: Option<f64>,
) -> Vec<DriveCommand> {
    let mut heading = initial_heading_deg.filter(|h| h.is_finite());
    let mut commands = Vec::with_capacity(path.edges.len());
    for &e in &path.edges {
        let Some(edge) = map.edges().get(e as usize) else {
            break;
        };
        let (a, b) = (map.node(edge.origin), map.node(edge.dest));
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        let direction = (dx != 0.0 || dy != 0.0).then(|| dy.atan2(dx).to_degrees());
        let angle_deg = match (heading, direction) {
            (Some(h), Some(d)) => relative_angle(d - h),
            _ => 0.0,
        };
        if direction.is_some() {
            heading = direction;
        }
        commands.push(DriveCommand {
            angle_deg,
            distance_m: edge.length,
            edge: e,
        });
    }
    commands
}

/// Folds an angle into `(-180, 180]`.
fn relative_angle(deg: f64) -> f64 {
    let a = deg.rem_euclid(360.0);
    if a > 180.0 {
        a - 360.0
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ontology::map::{EdgeSpec, Node, NodeKind};
    use proptest::prelude::*;

    fn map(points: &[(&str, f64, f64)], edges: &[(&str, &str)]) -> Map {
        let nodes = points
            .iter()
            .map(|&(id, x, y)| Node {
                id: id.into(),
                x,
                y,
                kind: NodeKind::Junction,
                zone: None,
                region: None,
            })
            .collect();
        let specs = edges
            .iter()
            .map(|&(o, d)| EdgeSpec {
                origin: o.into(),
                dest: d.into(),
                length: None,
                zone: None,
                speed_limit: None,
                bidirectional: true,
            })
            .collect();
        Map::new("t", "test", nodes, specs).unwrap()
    }

    /// The path along the given node ids (costs irrelevant here).
    fn path(map: &Map, ids: &[&str]) -> Path {
        let nodes: Vec<_> = ids.iter().map(|id| map.node_idx(id).unwrap()).collect();
        let edges: Vec<_> = nodes
            .windows(2)
            .map(|w| map.edge_between(w[0], w[1]).unwrap())
            .collect();
        let edge_costs = vec![1.0; edges.len()];
        Path {
            total: edges.len() as f64,
            nodes,
            edges,
            edge_costs,
        }
    }

    fn angles(cmds: &[DriveCommand]) -> Vec<f64> {
        cmds.iter().map(|c| c.angle_deg).collect()
    }

    #[test]
    fn straight_line_needs_no_turns() {
        let m = map(
            &[("a", 0.0, 0.0), ("b", 2.0, 0.0), ("c", 5.0, 0.0)],
            &[("a", "b"), ("b", "c")],
        );
        let cmds = drive_commands(&m, &path(&m, &["a", "b", "c"]), None);
        assert_eq!(angles(&cmds), vec![0.0, 0.0]);
        assert_eq!(
            cmds.iter().map(|c| c.distance_m).collect::<Vec<_>>(),
            vec![2.0, 3.0]
        );
        assert_eq!(cmds[0].to_string(), "GO-0-2.00");
        assert_eq!(cmds[1].edge, m.edge_idx("b", "c").unwrap());
    }

    #[test]
    fn left_turn_is_plus_90_right_turn_minus_90() {
        let m = map(
            &[
                ("a", 0.0, 0.0),
                ("b", 1.0, 0.0),
                ("up", 1.0, 1.5),
                ("down", 1.0, -1.0),
            ],
            &[("a", "b"), ("b", "up"), ("b", "down")],
        );
        let left = drive_commands(&m, &path(&m, &["a", "b", "up"]), None);
        assert!((left[1].angle_deg - 90.0).abs() < 1e-9, "{left:?}");
        assert_eq!(left[1].to_string(), "GO-90-1.50");
        let right = drive_commands(&m, &path(&m, &["a", "b", "down"]), None);
        assert!((right[1].angle_deg + 90.0).abs() < 1e-9, "{right:?}");
        assert_eq!(right[1].to_string(), "GO--90-1.00");
    }

    #[test]
    fn u_turn_is_180() {
        let m = map(&[("a", 0.0, 0.0), ("b", 1.0, 0.0)], &[("a", "b")]);
        let cmds = drive_commands(&m, &path(&m, &["a", "b", "a"]), None);
        assert!((cmds[1].angle_deg.abs() - 180.0).abs() < 1e-9, "{cmds:?}");
        let cmds = drive_commands(&m, &path(&m, &["b", "a", "b"]), None);
        assert!((cmds[1].angle_deg.abs() - 180.0).abs() < 1e-9, "{cmds:?}");
    }

    #[test]
    fn initial_heading_sets_the_first_turn() {
        let m = map(&[("a", 0.0, 0.0), ("b", 0.0, 1.0)], &[("a", "b")]);
        let p = path(&m, &["a", "b"]);
        // Facing east, the edge goes north: turn left.
        assert!((drive_commands(&m, &p, Some(0.0))[0].angle_deg - 90.0).abs() < 1e-9);
        // Facing west (or -180, the same heading): turn right.
        assert!((drive_commands(&m, &p, Some(180.0))[0].angle_deg + 90.0).abs() < 1e-9);
        assert!((drive_commands(&m, &p, Some(-180.0))[0].angle_deg + 90.0).abs() < 1e-9);
        assert!((drive_commands(&m, &p, Some(720.0 + 45.0))[0].angle_deg - 45.0).abs() < 1e-9);
    }

    #[test]
    fn display_rounds_to_a_tenth_and_never_prints_minus_zero() {
        let c = |a| DriveCommand {
            angle_deg: a,
            distance_m: 1.005,
            edge: 0,
        };
        assert_eq!(c(-0.01).to_string(), format!("GO-0-{:.2}", 1.005));
        assert_eq!(c(45.04).to_string(), format!("GO-45-{:.2}", 1.005));
        assert_eq!(c(-26.5651).to_string(), format!("GO--26.6-{:.2}", 1.005));
    }

    #[test]
    fn parse_rejects_what_is_not_a_command() {
        for bad in [
            "",
            "GO",
            "GO-90",
            "MOVE-1-2",
            "GO-x-1.00",
            "GO-90--1.00",
            "GO-NaN-1.0",
        ] {
            assert!(parse_go(bad).is_err(), "{bad:?} accepted");
        }
        assert_eq!(parse_go("GO--90-1.50"), Ok((-90.0, 1.5)));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        /// Walking the commands from the start node returns to every node of
        /// the path (within the rounding of the text form), and distances
        /// are the edge lengths.
        #[test]
        fn commands_replay_the_path(points in prop::collection::vec((-20.0..20.0f64, -20.0..20.0f64), 2..8), heading in -400.0..400.0f64) {
            let pts: Vec<(String, f64, f64)> = points.iter().enumerate().map(|(i, &(x, y))| (format!("p{i}"), x, y)).collect();
            prop_assume!(points.windows(2).all(|w| (w[0].0 - w[1].0).hypot(w[0].1 - w[1].1) > 1e-3));
            let refs: Vec<(&str, f64, f64)> = pts.iter().map(|(id, x, y)| (id.as_str(), *x, *y)).collect();
            let edges: Vec<(&str, &str)> = refs.windows(2).map(|w| (w[0].0, w[1].0)).collect();
            // Revisiting a pair of points would give a duplicate edge.
            let mut seen = std::collections::HashSet::new();
            prop_assume!(edges.iter().all(|&(a, b)| seen.insert((a.min(b), a.max(b)))));
            let m = map(&refs, &edges);
            let ids: Vec<&str> = refs.iter().map(|p| p.0).collect();
            let p = path(&m, &ids);
            let cmds = drive_commands(&m, &p, Some(heading));
            prop_assert_eq!(cmds.len(), p.edges.len());
            let (mut x, mut y, mut h) = (points[0].0, points[0].1, heading);
            for (i, c) in cmds.iter().enumerate() {
                prop_assert!(c.angle_deg > -180.0 - 1e-9 && c.angle_deg <= 180.0 + 1e-9);
                prop_assert_eq!(c.distance_m, m.edge(p.edges[i]).length);
                let (a, d) = parse_go(&c.to_string()).unwrap();
                prop_assert!((a - c.angle_deg).abs() <= 0.05 + 1e-9 && (d - c.distance_m).abs() <= 0.005 + 1e-9);
                h += c.angle_deg;
                x += c.distance_m * h.to_radians().cos();
                y += c.distance_m * h.to_radians().sin();
                let (tx, ty) = points[i + 1];
                prop_assert!((x - tx).abs() < 1e-6 && (y - ty).abs() < 1e-6, "command {} ends at ({}, {}), node at ({}, {})", i, x, y, tx, ty);
            }
        }
    }
}
