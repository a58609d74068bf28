//! Standard output of the commands, without panics: `println!` panics when stdout is closed
//! (`mpcbo runs | head -1`) or full (`> /dev/full`). Every command writes through
//! [`write()`] (the `outln!` and `out!` macros): a closed pipe silences further output, and the
//! command goes on to finish its work (its exit code says whether that succeeded); any other
//! write error is kept and reported by [`finish`] as the command ends, which then exits 1.
use std::io::{self, Write};
use std::sync::Mutex;

struct State {
    closed: bool,
    error: Option<String>,
}

static STATE: Mutex<State> = Mutex::new(State {
    closed: false,
    error: None,
});

fn note(s: &mut State, e: &io::Error) {
    if e.kind() == io::ErrorKind::BrokenPipe {
        s.closed = true;
    } else if s.error.is_none() {
        s.error = Some(e.to_string());
    }
}

/// Writes to stdout unless an earlier write failed.
pub fn write(args: std::fmt::Arguments) {
    let mut s = STATE.lock().unwrap_or_else(|e| e.into_inner());
    if s.closed || s.error.is_some() {
        return;
    }
    let mut o = io::stdout().lock();
    if let Err(e) = o.write_fmt(args) {
        note(&mut s, &e);
    }
}

/// True once stdout is closed or failing (a command may stop producing output early).
pub fn dead() -> bool {
    let s = STATE.lock().unwrap_or_else(|e| e.into_inner());
    s.closed || s.error.is_some()
}

/// How stdout fared.
#[derive(Debug, PartialEq, Eq)]
pub enum Status {
    /// Everything was written.
    Ok,
    /// The reader closed the pipe.
    Closed,
    /// A write failed (the error).
    Failed(String),
}

/// Flushes stdout and says how it fared.
pub fn finish() -> Status {
    let mut s = STATE.lock().unwrap_or_else(|e| e.into_inner());
    if !s.closed && s.error.is_none() {
        if let Err(e) = io::stdout().lock().flush() {
            note(&mut s, &e);
        }
    }
    match (&s.error, s.closed) {
        (Some(e), _) => Status::Failed(e.clone()),
        (None, true) => Status::Closed,
        (None, false) => Status::Ok,
    }
}
