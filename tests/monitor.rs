//! Tests of `knowmesh monitor` (placeholder until it lands).
