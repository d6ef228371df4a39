//! Standard output that never panics: `println!` panics when stdout is a closed pipe
//! (`ecoself model | head -5`) or a full device (`> /dev/full`), exit 101, and a command
//! that prints before it writes its file then never wrote it. [`outln!`] and [`out!`]
//! write and flush at once; the first failure is kept, later output is dropped, and the
//! command carries on (its files are still written). `main` then reports the failure and
//! exits with [`EXIT_STDOUT`].

use std::io::Write;
use std::sync::Mutex;

/// Exit code when the command's files were written but its standard output failed.
pub const EXIT_STDOUT: i32 = 3;

static FAILED: Mutex<Option<std::io::Error>> = Mutex::new(None);

/// Writes `args` to stdout unless an earlier write failed.
pub fn write(args: std::fmt::Arguments) {
    let mut failed = FAILED.lock().unwrap_or_else(|e| e.into_inner());
    if failed.is_none() {
        let mut out = std::io::stdout().lock();
        if let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) {
            *failed = Some(e);
        }
    }
}

/// The first write failure, if any.
pub fn failure() -> Option<std::io::Error> {
    FAILED.lock().unwrap_or_else(|e| e.into_inner()).take()
}

/// `print!` that never panics.
macro_rules! out {
    ($($t:tt)*) => { $crate::stdout::write(format_args!($($t)*)) };
}

/// `println!` that never panics.
macro_rules! outln {
    ($($t:tt)*) => { $crate::stdout::write(format_args!("{}\n", format_args!($($t)*))) };
}

pub(crate) use {out, outln};
