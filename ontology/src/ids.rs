//! Key-safe identifiers: node ids, robot ids, zone ids.
//!
//! Every id that becomes a zenoh key chunk (`edge/<origin>/<dest>`,
//! `agent/<id>`) must be non-empty, at most [`MAX_ID_LEN`] bytes, and made of
//! ASCII letters, digits, `_` and `-` only.

use thiserror::Error;

/// Longest id accepted anywhere in the protocol.
pub const MAX_ID_LEN: usize = 64;

/// Why an id is not key-safe.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum IdError {
    #[error("id is empty")]
    Empty,
    #[error("id {0:?} is longer than {MAX_ID_LEN} bytes")]
    TooLong(String),
    #[error("id {0:?} has a character other than letters, digits, '_' and '-'")]
    BadChar(String),
}

/// Checks that `id` may be used as a single zenoh key chunk.
pub fn check_id(id: &str) -> Result<(), IdError> {
    if id.is_empty() {
        return Err(IdError::Empty);
    }
    if id.len() > MAX_ID_LEN {
        return Err(IdError::TooLong(truncate(id)));
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Err(IdError::BadChar(truncate(id)));
    }
    Ok(())
}

/// Turns an arbitrary name into a key-safe id (used once, at map load):
/// every unsafe character becomes `_`.
pub fn sanitize_id(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "_".to_string()
    } else {
        s
    }
}

fn truncate(id: &str) -> String {
    id.chars().take(MAX_ID_LEN + 8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_safe_ids() {
        for id in ["r1", "port_A-3", "X", &"a".repeat(MAX_ID_LEN)] {
            assert_eq!(check_id(id), Ok(()), "{id}");
        }
    }

    #[test]
    fn refuses_unsafe_ids() {
        assert_eq!(check_id(""), Err(IdError::Empty));
        assert!(matches!(check_id("a/b"), Err(IdError::BadChar(_))));
        assert!(matches!(check_id("a*"), Err(IdError::BadChar(_))));
        assert!(matches!(check_id("é"), Err(IdError::BadChar(_))));
        assert!(matches!(
            check_id(&"a".repeat(MAX_ID_LEN + 1)),
            Err(IdError::TooLong(_))
        ));
    }

    #[test]
    fn sanitize_makes_safe_ids() {
        assert_eq!(sanitize_id("dock 3/a"), "dock_3_a");
        assert_eq!(check_id(&sanitize_id("x y z")), Ok(()));
    }
}

/// Ids to dense `u32`s, in the order first seen; never forgets one (ids are
/// few and short). Looking up a known id allocates nothing.
#[derive(Debug, Default, Clone)]
pub struct Interner {
    names: Vec<Box<str>>,
    idx: crate::FastHashMap<Box<str>, u32>,
}

impl Interner {
    /// The number of `name`, if interned.
    pub fn get(&self, name: &str) -> Option<u32> {
        self.idx.get(name).copied()
    }

    /// The number of `name`, interning it if new.
    pub fn intern(&mut self, name: &str) -> u32 {
        if let Some(i) = self.idx.get(name) {
            return *i;
        }
        let i = self.names.len() as u32;
        self.names.push(name.into());
        self.idx.insert(name.into(), i);
        i
    }

    /// How many names are interned (numbers run from 0 to this).
    pub fn count(&self) -> usize {
        self.names.len()
    }

    /// The id numbered `i`. Panics if `i` was not handed out by this interner.
    pub fn name(&self, i: u32) -> &str {
        &self.names[i as usize]
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Heap bytes held, approximately (for memory accounting).
    pub fn heap_bytes(&self) -> usize {
        let strings: usize = self.names.iter().map(|n| n.len() * 2).sum();
        strings
            + self.names.capacity() * std::mem::size_of::<Box<str>>()
            + table_bytes(self.idx.capacity(), std::mem::size_of::<(Box<str>, u32)>())
    }
}

/// Heap bytes of a std hash table with this `capacity()`: it keeps an eighth
/// of its buckets free, and one control byte per bucket.
pub fn table_bytes(capacity: usize, entry: usize) -> usize {
    capacity * 8 / 7 * (entry + 1)
}
