//! A child's output, read on threads of their own: its stdout's lines sent
//! to the supervisor's channel ([`forward_lines`]), its stderr tagged with
//! its name ([`tag_stderr`]).

use std::io::{BufRead, BufReader, Read};
use std::sync::mpsc;

/// What a child's stdout reader hears, tagged with the child's index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// One line the child printed, without its newline.
    Line(usize, String),
    /// The child's stdout closed: every line it printed has been sent.
    Eof(usize),
}

/// Reads `out` (a child's stdout) line by line on a thread of its own and
/// sends each line to `tx`, then [`Output::Eof`]; stops once the receiver
/// is gone. `T` is the supervisor's own event type.
pub fn forward_lines<T>(out: impl Read + Send + 'static, index: usize, tx: mpsc::Sender<T>)
where
    T: From<Output> + Send + 'static,
{
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(Output::Line(index, line).into()).is_err() {
                return;
            }
        }
        let _ = tx.send(Output::Eof(index).into());
    });
}

/// Copies `err` (a child's stderr) to this process's stderr, each line
/// prefixed with `[tag]`, on a thread of its own.
pub fn tag_stderr(tag: &str, err: impl Read + Send + 'static) {
    let tag = tag.to_string();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("[{tag}] {line}");
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn lines_then_the_end_arrive_in_order() {
        let (tx, rx) = mpsc::channel::<Output>();
        forward_lines(&b"one\ntwo\n"[..], 3, tx);
        let got: Vec<Output> = (0..3)
            .map(|_| rx.recv_timeout(Duration::from_secs(10)).unwrap())
            .collect();
        assert_eq!(
            got,
            [
                Output::Line(3, "one".into()),
                Output::Line(3, "two".into()),
                Output::Eof(3)
            ]
        );
    }
}
