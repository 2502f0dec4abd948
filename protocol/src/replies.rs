//! An answer to an `edge/**` query, encoded while the store is at hand.

use crate::codec::{Encode, ENCODING};
use ontology::ObservationRef;

use crate::keys;
use crate::wire::SIGNED_ENCODING;

/// The replies to one `edge/**` query, encoded: payloads grouped by edge key,
/// in the order pushed. Built from borrowed observations under the store's
/// lock (so that nothing but the payloads is allocated) and sent after it,
/// one key expression per edge ([`Self::into_groups`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Replies {
    signed: bool,
    /// Each edge key with the index in `payloads` of its first payload.
    groups: Vec<(String, usize)>,
    payloads: Vec<Vec<u8>>,
}

impl Replies {
    /// Replies with plain (version-1 or -3) payloads.
    pub fn new() -> Replies {
        Replies::default()
    }

    /// Replies with signed (version-2 or -4) payloads.
    pub fn signed() -> Replies {
        Replies {
            signed: true,
            ..Replies::default()
        }
    }

    /// The zenoh encoding every reply carries.
    pub fn encoding(&self) -> &'static str {
        if self.signed {
            SIGNED_ENCODING
        } else {
            ENCODING
        }
    }

    /// Adds one observation, encoded (plain replies).
    pub fn push(&mut self, obs: ObservationRef<'_>) {
        self.push_payload(obs.origin, obs.dest, obs.encode());
    }

    /// Adds one payload of edge `origin -> dest`, already encoded.
    pub fn push_payload(&mut self, origin: &str, dest: &str, payload: Vec<u8>) {
        let same = self
            .groups
            .last()
            .is_some_and(|(k, _)| keys::parse_edge_key(k) == Some((origin, dest)));
        if !same {
            self.groups
                .push((keys::edge_key(origin, dest), self.payloads.len()));
        }
        self.payloads.push(payload);
    }

    pub fn len(&self) -> usize {
        self.payloads.len()
    }

    pub fn is_empty(&self) -> bool {
        self.payloads.is_empty()
    }

    /// Every `(key, payload)`, in order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &[u8])> + '_ {
        self.groups
            .iter()
            .enumerate()
            .flat_map(move |(i, (key, start))| {
                self.payloads[*start..self.group_end(i)]
                    .iter()
                    .map(move |p| (key.as_str(), p.as_slice()))
            })
    }

    fn group_end(&self, i: usize) -> usize {
        self.groups
            .get(i + 1)
            .map_or(self.payloads.len(), |(_, s)| *s)
    }

    /// Each edge key with its payloads, in order, for sending.
    pub fn into_groups(self) -> impl Iterator<Item = (String, Vec<Vec<u8>>)> {
        let mut payloads = self.payloads;
        let mut out = Vec::with_capacity(self.groups.len());
        // From the back, so that each group is split off the end.
        for (key, start) in self.groups.into_iter().rev() {
            out.push((key, payloads.split_off(start)));
        }
        out.into_iter().rev()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ontology::Observation;

    fn obs(seq: u64, o: &str, d: &str) -> Observation {
        Observation {
            robot: "r1".into(),
            seq,
            origin: o.into(),
            dest: d.into(),
            started_at: 0,
            finished_at: 1_000_000_000,
            travel_time_s: 1.0,
            held_s: 0.0,
        }
    }

    #[test]
    fn groups_consecutive_payloads_of_one_edge_under_one_key() {
        let all = [
            obs(1, "a", "b"),
            obs(2, "a", "b"),
            obs(3, "b", "c"),
            obs(4, "a", "b"),
        ];
        let mut r = Replies::new();
        for o in &all {
            r.push(o.view());
        }
        assert_eq!(r.len(), 4);
        assert_eq!(r.encoding(), ENCODING);
        let flat: Vec<(String, Vec<u8>)> =
            r.iter().map(|(k, p)| (k.to_string(), p.to_vec())).collect();
        let want: Vec<(String, Vec<u8>)> = all.iter().map(|o| (o.key(), o.encode())).collect();
        assert_eq!(flat, want);
        let groups: Vec<(String, usize)> = r.into_groups().map(|(k, p)| (k, p.len())).collect();
        assert_eq!(
            groups,
            vec![
                ("edge/a/b".into(), 2),
                ("edge/b/c".into(), 1),
                ("edge/a/b".into(), 1)
            ]
        );
        assert!(Replies::new().into_groups().next().is_none());
        assert_eq!(Replies::signed().encoding(), SIGNED_ENCODING);
    }
}
