//! Printing that survives its reader going away.
//!
//! SIGPIPE stays ignored (Rust's default): a robot, a served simulator or a
//! Foxglove viewer that vanishes while we write to its socket is then an
//! error the code handles (a robot fault, journaled, exit 3), not a silent
//! death by signal. With SIGPIPE ignored, a closed stdout or stderr
//! (`kitpick … | head`) shows up as an error on print, which `println!`
//! turns into a panic; these macros drop the output instead, so a run whose
//! reader left still stops the robot and closes its journal.

use std::fmt;
use std::io::Write;

/// Writes to stdout; a closed stdout is not an error of ours.
pub fn stdout(args: fmt::Arguments, newline: bool) {
    let mut o = std::io::stdout().lock();
    let _ = o.write_fmt(args);
    if newline {
        let _ = o.write_all(b"\n");
    }
}

/// Writes a line to stderr; a closed stderr is not an error of ours.
pub fn stderr_line(args: fmt::Arguments) {
    let mut e = std::io::stderr().lock();
    let _ = e.write_fmt(args);
    let _ = e.write_all(b"\n");
}

/// `print!` that drops its output when stdout is closed.
macro_rules! out {
    ($($t:tt)*) => { $crate::out::stdout(format_args!($($t)*), false) };
}

/// `println!` that drops its output when stdout is closed.
macro_rules! outln {
    () => { $crate::out::stdout(format_args!(""), true) };
    ($($t:tt)*) => { $crate::out::stdout(format_args!($($t)*), true) };
}

/// `eprintln!` that drops its output when stderr is closed.
macro_rules! errln {
    ($($t:tt)*) => { $crate::out::stderr_line(format_args!($($t)*)) };
}
