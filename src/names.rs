//! Enums chosen by name (on the command line, in configs, in trace headers and plans): each
//! enum's names live in one table, from which [`named!`](crate::named) derives `ALL`, `name()`,
//! [`Named`], `FromStr` and, for enums without parameters, `Display`.

use crate::error::{Error, Result};

/// Parses `s` against `(name, value)` pairs; the error names the config `field` and lists the
/// valid names.
pub fn parse<T: Copy>(
    s: &str,
    field: &'static str,
    kind: &str,
    table: impl IntoIterator<Item = (&'static str, T)> + Clone,
) -> Result<T> {
    table
        .clone()
        .into_iter()
        .find(|(n, _)| *n == s)
        .map(|(_, v)| v)
        .ok_or_else(|| {
            let valid: Vec<&str> = table.into_iter().map(|(n, _)| n).collect();
            Error::config(
                field,
                format!("unknown {kind} `{s}` (valid: {})", valid.join(", ")),
            )
        })
}

/// An enum chosen by name (implemented by [`named!`](crate::named)), for what lists the
/// names, e.g. a command line's help.
pub trait Named {
    /// The names, in table order.
    fn names() -> Vec<&'static str>;
}

/// Derives `ALL` (every value, in table order; parameters at their defaults), `name()`,
/// [`Named`] and `FromStr` from one table of `pattern => "name" = default value` rows, and `Display` (the
/// name) for enums whose rows are bare variants.
///
/// `field` is the config field the enum sets (named in parse errors), `kind` what a value is
/// called in messages.
#[macro_export]
#[doc(hidden)]
macro_rules! named {
    // Bare variants: `Variant => "name"`; Display prints the name.
    ($ty:ident, $field:literal, $kind:literal, [$($var:ident => $name:literal),+ $(,)?]) => {
        $crate::named!(@impl $ty, $field, $kind, [$($ty::$var => $name = $ty::$var),+]);
        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
    // Variants with parameters: `pattern => "name" = value with the default parameters`.
    ($ty:ident, $field:literal, $kind:literal, params [$($pat:pat => $name:literal = $val:expr),+ $(,)?]) => {
        $crate::named!(@impl $ty, $field, $kind, [$($pat => $name = $val),+]);
    };
    (@impl $ty:ident, $field:literal, $kind:literal, [$($pat:pat => $name:literal = $val:expr),+]) => {
        impl $ty {
            #[doc = concat!("Every ", $kind, ", in table order (parameters at their defaults).")]
            pub const ALL: [$ty; [$($name),+].len()] = [$($val),+];

            #[doc = concat!("The name of this ", $kind, " on the command line and in files.")]
            pub fn name(self) -> &'static str {
                match self {
                    $($pat => $name),+
                }
            }
        }
        impl $crate::names::Named for $ty {
            fn names() -> Vec<&'static str> {
                $ty::ALL.iter().map(|v| v.name()).collect()
            }
        }
        impl std::str::FromStr for $ty {
            type Err = $crate::Error;
            fn from_str(s: &str) -> $crate::Result<Self> {
                $crate::names::parse(s, $field, $kind, $ty::ALL.map(|v| (v.name(), v)))
            }
        }
    };
}
