//! The command line's helpers; `main.rs` holds the commands, their arguments and what they
//! print.
//!
//! | file | what |
//! |---|---|
//! | `parse.rs` | value parsers whose help lists the valid values, and clap errors in one line |
//! | `settings.rs` | `--config FILE`, `--set key=value` and the run options as configuration settings |
//! | `progress.rs` | the progress bar, or plain lines without a terminal; Ctrl-C |
//! | `run_config.rs` | a run folder's `config.json` brought back to its checkpoint's configuration |

pub mod parse;
pub mod progress;
pub mod run_config;
pub mod settings;
