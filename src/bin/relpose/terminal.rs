//! Printing that never panics. `println!`, `print!` and `eprintln!` in the command line are
//! these: where stdout's reader has gone (`relpose align ... | head -n 1`) the printing stops
//! quietly and the work and its files go on; any other failure to write stdout (a full device)
//! is remembered and reported once at the end, with exit code 1; a failure to write stderr
//! loses only the message.

use std::io::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

static STDOUT_DONE: AtomicBool = AtomicBool::new(false);
static STDOUT_FAILURE: Mutex<Option<String>> = Mutex::new(None);

/// Writes to stdout unless an earlier write failed.
pub(crate) fn out(args: std::fmt::Arguments, newline: bool) {
    if STDOUT_DONE.load(Ordering::Relaxed) {
        return;
    }
    let mut lock = std::io::stdout().lock();
    let written = lock
        .write_fmt(args)
        .and_then(|_| {
            if newline {
                lock.write_all(b"\n")
            } else {
                Ok(())
            }
        })
        .and_then(|_| lock.flush());
    if let Err(e) = written {
        STDOUT_DONE.store(true, Ordering::Relaxed);
        if e.kind() != std::io::ErrorKind::BrokenPipe {
            *STDOUT_FAILURE.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
        }
    }
}

/// Writes to stderr; a failure loses the message and nothing else.
pub(crate) fn err(args: std::fmt::Arguments) {
    let mut lock = std::io::stderr().lock();
    let _ = lock.write_fmt(args).and_then(|_| lock.write_all(b"\n"));
}

/// Why stdout could not be written, other than its reader leaving.
pub(crate) fn stdout_failure() -> Option<String> {
    STDOUT_FAILURE
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone()
}

macro_rules! println {
    () => {
        $crate::terminal::out(format_args!(""), true)
    };
    ($($arg:tt)*) => {
        $crate::terminal::out(format_args!($($arg)*), true)
    };
}

macro_rules! print {
    ($($arg:tt)*) => {
        $crate::terminal::out(format_args!($($arg)*), false)
    };
}

macro_rules! eprintln {
    ($($arg:tt)*) => {
        $crate::terminal::err(format_args!($($arg)*))
    };
}
