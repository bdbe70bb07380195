//! Value parsers and errors of the command line.
//!
//! A named enum's parser lists the names in `--help` (`[possible values: ...]`) and parses
//! through the enum's own `FromStr`, so that a wrong value's error lists them too. Every clap
//! error is one line ([`one_line`]), keeping clap's `tip:` (a similar subcommand or option).

use clap::builder::{PossibleValue, TypedValueParser};
use sbppo::Error;
use sbppo::names::Named;
use std::ffi::OsStr;
use std::marker::PhantomData;
use std::path::PathBuf;
use std::str::FromStr;

/// `s` parsed by `T`'s `FromStr`, its error as the message.
pub fn parse<T: FromStr<Err = Error>>(s: &str) -> Result<T, String> {
    s.parse().map_err(|e: Error| match e {
        Error::Usage(m) | Error::Config { reason: m, .. } => m,
        other => other.to_string(),
    })
}

/// A comma-separated list (a newtype, so that clap takes it as one value).
#[derive(Clone)]
pub struct List<T>(pub Vec<T>);

/// The parser of a named enum `T`, or (`LIST`) of a comma-separated list of them.
#[derive(Clone)]
pub struct NamedParser<T, const LIST: bool = false>(PhantomData<fn() -> T>);

/// The parser of one named value.
pub fn named<T>() -> NamedParser<T> {
    NamedParser(PhantomData)
}

/// The parser of a comma-separated list of named values.
pub fn named_list<T>() -> NamedParser<T, true> {
    NamedParser(PhantomData)
}

fn parse_list<T: FromStr<Err = Error>>(s: &str) -> Result<List<T>, String> {
    s.split(',')
        .map(|x| parse::<T>(x.trim()))
        .collect::<Result<_, _>>()
        .map(List)
}

fn possible<T: Named>() -> Option<Box<dyn Iterator<Item = PossibleValue> + 'static>> {
    Some(Box::new(T::names().into_iter().map(PossibleValue::new)))
}

impl<T> TypedValueParser for NamedParser<T, false>
where
    T: Named + FromStr<Err = Error> + Clone + Send + Sync + 'static,
{
    type Value = T;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &OsStr,
    ) -> Result<T, clap::Error> {
        TypedValueParser::parse_ref(&parse::<T>, cmd, arg, value)
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        possible::<T>()
    }
}

impl<T> TypedValueParser for NamedParser<T, true>
where
    T: Named + FromStr<Err = Error> + Clone + Send + Sync + 'static,
{
    type Value = List<T>;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &OsStr,
    ) -> Result<List<T>, clap::Error> {
        TypedValueParser::parse_ref(&parse_list::<T>, cmd, arg, value)
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        possible::<T>()
    }
}

/// `on` or `off` (or `true` or `false`, as `--set` and config files say it).
pub fn on_off(s: &str) -> Result<bool, String> {
    match s {
        "on" | "true" => Ok(true),
        "off" | "false" => Ok(false),
        _ => Err(format!("`{s}` is not on/off (or true/false)")),
    }
}

/// An action mask: `off`, `on` or `v2`, with `false` and `true` for `off` and `on` (the one
/// boolean vocabulary of the other on/off options).
pub fn action_mask(s: &str) -> Result<sbppo::env::ActionMask, String> {
    match s {
        "true" => Ok(sbppo::env::ActionMask::On),
        "false" => Ok(sbppo::env::ActionMask::Off),
        _ => s
            .parse()
            .map_err(|_| format!("`{s}` is not off, on or v2 (or false/true)")),
    }
}

/// A path that exists (a file or a directory): a missing one is named before any work.
pub fn existing(s: &str) -> Result<PathBuf, String> {
    let p = PathBuf::from(s);
    // `symlink_metadata` would accept a dangling link; what is read is its target.
    match p.try_exists() {
        Ok(true) => Ok(p),
        Ok(false) => Err(format!("{s} does not exist")),
        Err(e) => Err(format!("{s}: {e}")),
    }
}

/// A positive finite number.
pub fn positive_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a positive number")),
    }
}

/// A finite number >= 0.
pub fn non_negative_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a number >= 0")),
    }
}

/// `N` of `--checkpoint-every N`: a whole number of iterations, at least 1.
pub fn checkpoint_every(s: &str) -> Result<u64, String> {
    match s.parse::<u64>() {
        Ok(k) if k >= 1 => Ok(k),
        _ => Err(format!(
            "`{s}` is not a number of iterations >= 1 (a checkpoint every N iterations; the last \
             iteration and a stop always write one)"
        )),
    }
}

/// The most threads `--threads` accepts.
pub const MAX_THREADS: u64 = 1024;

/// Training threads: 1 up to [`MAX_THREADS`] (the results are the same for any count).
pub fn threads(s: &str) -> Result<u64, String> {
    match s.parse::<u64>() {
        Ok(k) if (1..=MAX_THREADS).contains(&k) => Ok(k),
        _ => Err(format!(
            "`{s}` is not a number of threads in 1..={MAX_THREADS} (the results are the same \
             for any count)"
        )),
    }
}

/// A clap error as one line: its message, clap's `tip:` lines (a similar subcommand, option or
/// value exists), and where the help is; clap's usage block is left out.
pub fn one_line(rendered: &str) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut lines = rendered.lines().map(str::trim);
    // The message: up to the first blank line.
    let head: Vec<&str> = lines.by_ref().take_while(|l| !l.is_empty()).collect();
    parts.push(head.join(" "));
    let mut usage = None;
    for l in lines {
        if let Some(tip) = l.strip_prefix("tip:") {
            parts.push(format!("tip:{tip}"));
        } else if let Some(u) = l.strip_prefix("Usage:") {
            // `sbppo train <--out ...>`: the command is the words before the first option.
            let command: Vec<&str> = u
                .split_whitespace()
                .take_while(|w| !w.starts_with(['-', '<', '[']))
                .collect();
            usage = Some(command.join(" "));
        }
    }
    let mut line = parts.join("; ");
    if let Some(cmd) = usage.filter(|c| !c.is_empty()) {
        line.push_str(&format!(" (see `{cmd} --help`)"));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clap_errors_keep_their_tip_in_one_line() {
        let rendered = "error: unexpected argument '--iteration' found\n\n  tip: a similar argument \
                        exists: '--iterations'\n\nUsage: sbppo train <--out <DIR>|--resume <DIR>>\n\n\
                        For more information, try '--help'.\n";
        assert_eq!(
            one_line(rendered),
            "error: unexpected argument '--iteration' found; tip: a similar argument exists: \
             '--iterations' (see `sbppo train --help`)"
        );
    }
}
