//! Tests of `knowmesh experiment` (placeholder until it lands).
