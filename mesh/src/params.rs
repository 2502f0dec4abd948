//! Selector parameters of an `edge/**` query: `since`, `until`, `limit`, `robot`.
//!
//! `edge/**?since=<ns>;until=<ns>;limit=<n per edge>;robot=<id>`. Unknown
//! parameters are ignored; malformed ones are an error (the queryable
//! replies with it rather than staying silent). Parsing is pure and total:
//! it never panics and never allocates more than its input.

use ontology::ids::check_id;
use ontology::store::Query;
use thiserror::Error;

/// Largest `limit` accepted (newest n per edge).
pub const MAX_LIMIT: usize = 100_000;

/// Parsed parameters of a fetch.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FetchParams {
    /// Only observations finished at or after this mission time (ns).
    pub since: Option<u64>,
    /// Only observations finished at or before this mission time (ns).
    pub until: Option<u64>,
    /// Newest `limit` per edge.
    pub limit: Option<usize>,
    /// Only this robot's observations.
    pub robot: Option<String>,
}

/// A malformed selector parameter.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ParamError {
    #[error("parameter {name}={value:?}: {reason}")]
    Bad {
        name: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("since {since} is after until {until}")]
    EmptyRange { since: u64, until: u64 },
}

impl FetchParams {
    /// Parses zenoh selector parameters (`a=1;b=2`; `&` is accepted too).
    pub fn parse(params: &str) -> Result<FetchParams, ParamError> {
        let mut out = FetchParams::default();
        for pair in params.split([';', '&']).filter(|p| !p.is_empty()) {
            let (name, value) = pair.split_once('=').unwrap_or((pair, ""));
            match name {
                "since" => out.since = Some(parse_u64("since", value)?),
                "until" => out.until = Some(parse_u64("until", value)?),
                "limit" => {
                    let n = parse_u64("limit", value)?;
                    if n == 0 || n > MAX_LIMIT as u64 {
                        return Err(bad("limit", value, "must be between 1 and 100000"));
                    }
                    out.limit = Some(n as usize);
                }
                "robot" => {
                    check_id(value).map_err(|_| bad("robot", value, "not a key-safe robot id"))?;
                    out.robot = Some(value.to_string());
                }
                _ => {} // unknown parameters are ignored (protocol.md)
            }
        }
        if let (Some(since), Some(until)) = (out.since, out.until) {
            if since > until {
                return Err(ParamError::EmptyRange { since, until });
            }
        }
        Ok(out)
    }

    /// Formats as selector parameters, the inverse of [`FetchParams::parse`].
    pub fn to_selector_params(&self) -> String {
        let mut parts = Vec::new();
        if let Some(s) = self.since {
            parts.push(format!("since={s}"));
        }
        if let Some(u) = self.until {
            parts.push(format!("until={u}"));
        }
        if let Some(l) = self.limit {
            parts.push(format!("limit={l}"));
        }
        if let Some(r) = &self.robot {
            parts.push(format!("robot={r}"));
        }
        parts.join(";")
    }

    /// The store query these parameters ask for (over whatever edges match the key).
    pub fn to_query(&self) -> Query {
        Query {
            since: self.since,
            until: self.until,
            limit_per_edge: self.limit,
            robot: self.robot.clone(),
            ..Query::default()
        }
    }
}

fn bad(name: &'static str, value: &str, reason: &'static str) -> ParamError {
    ParamError::Bad {
        name,
        value: value.chars().take(64).collect(),
        reason,
    }
}

fn parse_u64(name: &'static str, value: &str) -> Result<u64, ParamError> {
    if value.is_empty() || value.len() > 20 || !value.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad(
            name,
            value,
            "expected a non-negative integer (ns of mission time)",
        ));
    }
    value
        .parse()
        .map_err(|_| bad(name, value, "integer out of range"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_all_parameters() {
        let p = FetchParams::parse("since=10;until=20;limit=5;robot=r1;_time=[now()..]").unwrap();
        assert_eq!(
            p,
            FetchParams {
                since: Some(10),
                until: Some(20),
                limit: Some(5),
                robot: Some("r1".into())
            }
        );
        assert_eq!(FetchParams::parse(&p.to_selector_params()).unwrap(), p);
        assert_eq!(FetchParams::parse("").unwrap(), FetchParams::default());
    }

    #[test]
    fn refuses_malformed_parameters() {
        for bad in [
            "since=-1",
            "since=abc",
            "since=",
            "until=1e9",
            "limit=0",
            "limit=100001",
            "robot=a/b",
            "robot=",
            "since=99999999999999999999",
            "since=5;until=4",
        ] {
            assert!(FetchParams::parse(bad).is_err(), "{bad} was accepted");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2048))]
        #[test]
        fn parsing_arbitrary_text_never_panics(s in ".{0,200}") {
            let _ = FetchParams::parse(&s);
        }

        #[test]
        fn parsing_parameter_shaped_text_never_panics(
            parts in proptest::collection::vec(("(since|until|limit|robot|x)", "[0-9a-z=;&-]{0,24}"), 0..8)) {
            let s: Vec<String> = parts.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let _ = FetchParams::parse(&s.join(";"));
        }
    }
}
