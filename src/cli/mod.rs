//! The command line's helpers; `main.rs` holds the commands, their arguments and what they
//! print.
//!
//! | file | what |
//! |---|---|
//! | `parse.rs` | value parsers whose help lists the valid values, and clap errors in one line |
//! | `settings.rs` | `--config FILE`, `--set key=value` and the run options as configuration settings |
//! | `progress.rs` | the progress bar, or plain lines without a terminal; Ctrl-C |
//! | `table.rs` | numbers to 4 significant digits and aligned tables, for output people read |
//! | `run_config.rs` | a run folder's `config.json` brought back to its checkpoint's configuration |

pub mod parse;
pub mod progress;
pub mod run_config;
pub mod settings;
pub mod table;

/// The command as the user invoked it (`argv[0]`: `sbppo`, `./target/release/sbppo`), for the
/// commands a message suggests to run next.
pub fn bin() -> String {
    std::env::args_os()
        .next()
        .map(|a| a.to_string_lossy().into_owned())
        .filter(|a| !a.is_empty())
        .unwrap_or_else(|| "sbppo".into())
}
