//! monitor (placeholder)
