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
