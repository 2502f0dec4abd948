//! A sample's key and payload, however the transport holds it.

use std::borrow::Cow;

/// A sample's key and payload, read in place: a [`RawSample`], or the
/// transport's own sample type (the `mesh` crate implements it for zenoh's).
pub trait SampleView {
    fn key(&self) -> &str;
    fn payload(&self) -> Cow<'_, [u8]>;
}

/// One raw sample or reply: its key and payload, before validation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    pub key: String,
    pub payload: Vec<u8>,
}

impl SampleView for RawSample {
    fn key(&self) -> &str {
        &self.key
    }
    fn payload(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.payload)
    }
}
