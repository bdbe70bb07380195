//! Config structs as flat `key=value` pairs, derived by serde, so that the structs are the one
//! schema: a new field of [`EnvConfig`](crate::env::EnvConfig) or
//! [`TrainConfig`](crate::ppo::TrainConfig) is written, read and checked without an edit here.
//! Trace headers (`# env.n_uavs=10`) and the command line's `--set key=value` overrides both
//! speak this form.
//!
//! A struct under `prefix` becomes one pair per field, `prefix.field=value` (`field` alone under
//! the empty prefix), in declaration order. An enum writes its variant's name (serde's, which
//! the config enums keep equal to their [`named!`](crate::named) names), then its parameters as
//! sub-keys (`env.connectivity=penalty`, `env.connectivity.weight=5`). `None` is `none`,
//! `Some(v)` is `v`; numbers use Rust's shortest round-trip formatting; text is escaped (`\\`,
//! `\n`, `\r`, `\u{..}`) so that each value stays on its line.

use serde::de::{self, DeserializeOwned, IntoDeserializer, Visitor};
use serde::ser::{self, Impossible, Serialize};
use std::fmt::{self, Write as _};

/// An error of flat pairs: the message, naming the line and key where there is one.
#[derive(Debug)]
pub(crate) struct FlatError(pub String);

impl fmt::Display for FlatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for FlatError {}

impl ser::Error for FlatError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        FlatError(msg.to_string())
    }
}

impl de::Error for FlatError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        FlatError(msg.to_string())
    }
}

type Res<T> = std::result::Result<T, FlatError>;

fn unsupported<T>(what: &str) -> Res<T> {
    Err(FlatError(format!(
        "a flat key=value form cannot hold {what}"
    )))
}

/// A short, one-line, quoted rendering of untrusted text for error messages (cut after 40
/// characters).
pub(crate) fn show(s: &str) -> String {
    const MAX: usize = 40;
    let mut t: String = s.chars().take(MAX).collect();
    if s.chars().nth(MAX).is_some() {
        t.push_str("...");
    }
    format!("{t:?}")
}

/// `name` under `prefix`: `prefix.name`, or `name` under the empty prefix.
fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

pub(crate) fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{{{:x}}}", c as u32);
            }
            c => out.push(c),
        }
    }
    out
}

fn unescape(s: &str) -> std::result::Result<String, String> {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match it.next() {
            Some('\\') => out.push('\\'),
            Some('n') => out.push('\n'),
            Some('r') => out.push('\r'),
            Some('u') => {
                if it.next() != Some('{') {
                    return Err("`\\u` must be followed by `{hex}`".into());
                }
                let hex: String = it.by_ref().take_while(|&c| c != '}').take(9).collect();
                let ch = u32::from_str_radix(&hex, 16).ok().and_then(char::from_u32);
                out.push(ch.ok_or_else(|| format!("bad escape `\\u{{{}}}`", show(&hex)))?);
            }
            other => {
                return Err(format!(
                    "unknown escape `\\{}`",
                    other.map(String::from).unwrap_or_default().escape_default()
                ));
            }
        }
    }
    Ok(out)
}

// ---- Writing: a serde Serializer that flattens a value into (key, value) lines.

/// `value` as `(key, value)` pairs under `prefix`.
pub(crate) fn lines(prefix: &str, value: &impl Serialize) -> Res<Vec<(String, String)>> {
    let mut out = Vec::new();
    value.serialize(Writer {
        key: prefix.to_string(),
        out: &mut out,
    })?;
    Ok(out)
}

/// Writes the value at `key` (and its fields or parameters under `key.`).
struct Writer<'a> {
    key: String,
    out: &'a mut Vec<(String, String)>,
}

impl Writer<'_> {
    fn put(self, value: impl fmt::Display) -> Res<()> {
        self.out.push((self.key, value.to_string()));
        Ok(())
    }

    fn field(&mut self, name: &str) -> Writer<'_> {
        Writer {
            key: join(&self.key, name),
            out: self.out,
        }
    }
}

/// Serializer methods for values written as they display.
macro_rules! put_display {
    ($($method:ident: $ty:ty),+) => {
        $(fn $method(self, v: $ty) -> Res<()> {
            self.put(v)
        })+
    };
}

/// Serializer methods for what the flat form cannot hold: each refuses, naming it.
macro_rules! refuse {
    ($($method:ident($($arg:ty),*) -> $ret:ty = $what:literal;)+) => {
        $(fn $method(self, $(_: $arg),*) -> Res<$ret> {
            unsupported($what)
        })+
    };
}

impl ser::Serializer for Writer<'_> {
    type Ok = ();
    type Error = FlatError;
    type SerializeSeq = Impossible<(), FlatError>;
    type SerializeTuple = Impossible<(), FlatError>;
    type SerializeTupleStruct = Impossible<(), FlatError>;
    type SerializeTupleVariant = Impossible<(), FlatError>;
    type SerializeMap = Impossible<(), FlatError>;
    type SerializeStruct = Self;
    type SerializeStructVariant = Self;

    put_display!(serialize_bool: bool, serialize_i8: i8, serialize_i16: i16, serialize_i32: i32,
        serialize_i64: i64, serialize_u8: u8, serialize_u16: u16, serialize_u32: u32,
        serialize_u64: u64, serialize_f32: f32, serialize_f64: f64);

    fn serialize_char(self, v: char) -> Res<()> {
        self.put(escape(v.encode_utf8(&mut [0; 4])))
    }
    fn serialize_str(self, v: &str) -> Res<()> {
        self.put(escape(v))
    }
    fn serialize_none(self) -> Res<()> {
        self.put("none")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, value: &T) -> Res<()> {
        value.serialize(self)
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, variant: &'static str) -> Res<()> {
        self.put(variant)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &str, v: &T) -> Res<()> {
        v.serialize(self)
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Res<Self> {
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Res<Self> {
        self.out.push((self.key.clone(), variant.to_string()));
        Ok(self)
    }

    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &str,
        _: u32,
        _: &str,
        _: &T,
    ) -> Res<()> {
        unsupported("an enum variant with an unnamed parameter")
    }

    refuse! {
        serialize_bytes(&[u8]) -> () = "bytes";
        serialize_unit() -> () = "a unit";
        serialize_unit_struct(&str) -> () = "a unit struct";
        serialize_seq(Option<usize>) -> Self::SerializeSeq = "a sequence";
        serialize_tuple(usize) -> Self::SerializeTuple = "a tuple";
        serialize_tuple_struct(&str, usize) -> Self::SerializeTupleStruct = "a tuple struct";
        serialize_tuple_variant(&str, u32, &str, usize) -> Self::SerializeTupleVariant =
            "an enum variant with unnamed parameters";
        serialize_map(Option<usize>) -> Self::SerializeMap = "a map";
    }
}

impl ser::SerializeStruct for Writer<'_> {
    type Ok = ();
    type Error = FlatError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, name: &'static str, v: &T) -> Res<()> {
        v.serialize(self.field(name))
    }
    fn end(self) -> Res<()> {
        Ok(())
    }
}

impl ser::SerializeStructVariant for Writer<'_> {
    type Ok = ();
    type Error = FlatError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, name: &'static str, v: &T) -> Res<()> {
        v.serialize(self.field(name))
    }
    fn end(self) -> Res<()> {
        Ok(())
    }
}

// ---- Reading: a serde Deserializer that walks the struct and takes each key's pair.

/// Where a [`Reader`] takes the value of each key from: [`Pairs`] (a file's lines, or
/// overrides), or a [`Probe`] that answers every key with a neutral value and notes the key.
trait Source {
    /// The raw value at `key` and where it came from (see [`at`]); `neutral` is the probe's
    /// answer (a valid value of the type asked for).
    fn take(&mut self, key: &str, neutral: &'static str) -> Res<(String, Option<usize>)>;
    /// Whether the optional value at `key` is `none` (then taken).
    fn is_none(&mut self, key: &str) -> Res<bool>;
    /// The variant named at `key`.
    fn variant(&mut self, key: &str, variants: &'static [&'static str]) -> Res<&'static str>;
}

/// The start of a message about a pair from file line `line` (`line 12: `), or nothing for a
/// pair from no file (an override).
fn at(line: Option<usize>) -> String {
    line.map_or_else(String::new, |l| format!("line {l}: "))
}

/// One `key=value` pair: a `# key=value` line of a trace file, or an override.
#[derive(Debug, Clone)]
pub(crate) struct Entry {
    key: String,
    value: String,
    /// The file line it came from, if any.
    pub line: Option<usize>,
    used: bool,
}

/// `key=value` pairs to read a struct from, each read at most once.
#[derive(Debug, Default)]
pub(crate) struct Pairs {
    entries: Vec<Entry>,
}

fn lacks(key: &str) -> FlatError {
    FlatError(format!("the header lacks the key `{key}`"))
}

impl Pairs {
    /// Adds a pair from file line `line`, if any; a key given twice is an error naming both
    /// lines.
    pub fn push(&mut self, key: &str, value: &str, line: Option<usize>) -> Res<()> {
        if let Some(e) = self.entry(key) {
            let first = e
                .line
                .map_or_else(String::new, |l| format!(" (first on line {l})"));
            return Err(FlatError(format!(
                "{}duplicate header key `{key}`{first}",
                at(line)
            )));
        }
        self.entries.push(Entry {
            key: key.to_string(),
            value: value.to_string(),
            line,
            used: false,
        });
        Ok(())
    }

    /// The pair of `key`.
    pub fn entry(&self, key: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.key == key)
    }

    /// Reads a `T` from the keys under `prefix`.
    pub fn read<T: DeserializeOwned>(&mut self, prefix: &str) -> Res<T> {
        T::deserialize(Reader::new(self, prefix.to_string()))
    }

    /// Fails on the first pair no [`Pairs::read`] took: a key of another variant's parameters.
    pub fn all_used(&self) -> Res<()> {
        match self.entries.iter().find(|e| !e.used) {
            Some(e) => Err(FlatError(format!(
                "{}header key `{}` does not apply to this configuration",
                at(e.line),
                e.key
            ))),
            None => Ok(()),
        }
    }
}

impl Source for Pairs {
    fn take(&mut self, key: &str, _: &'static str) -> Res<(String, Option<usize>)> {
        let e = self.entries.iter_mut().find(|e| e.key == key);
        let e = e.ok_or_else(|| lacks(key))?;
        e.used = true;
        Ok((e.value.clone(), e.line))
    }

    fn is_none(&mut self, key: &str) -> Res<bool> {
        let none = self.entry(key).ok_or_else(|| lacks(key))?.value.trim() == "none";
        if none {
            self.take(key, "")?;
        }
        Ok(none)
    }

    fn variant(&mut self, key: &str, variants: &'static [&'static str]) -> Res<&'static str> {
        let (v, line) = self.take(key, "")?;
        let v = v.trim();
        variants
            .iter()
            .find(|&&name| name == v)
            .copied()
            .ok_or_else(|| {
                FlatError(format!(
                    "{}{key}: unknown value {} (valid: {})",
                    at(line),
                    show(v),
                    variants.join(", ")
                ))
            })
    }
}

/// Every key a `T` under `prefix` can hold, over every combination of its enums' variants.
pub(crate) fn keys<T: DeserializeOwned>(prefix: &str) -> Vec<String> {
    let mut probe = Probe::default();
    loop {
        probe.met.clear();
        // A probe answers every key, so only an unsupported type stops the walk early.
        let _ = T::deserialize(Reader::new(&mut probe, prefix.to_string()));
        // The next combination: an odometer over the enums met, the last one turning fastest.
        let Some(d) = (0..probe.met.len())
            .rev()
            .find(|&d| probe.pick(d) + 1 < probe.met[d])
        else {
            return probe.keys;
        };
        probe.picks = (0..d)
            .map(|e| probe.pick(e))
            .chain([probe.pick(d) + 1])
            .collect();
    }
}

/// A [`Source`] that answers every key, noting it, and picks variants by `picks`.
#[derive(Debug, Default)]
struct Probe {
    keys: Vec<String>,
    /// The variant to pick at each enum met, in walk order (0 past the end).
    picks: Vec<usize>,
    /// The number of variants of each enum met in this walk.
    met: Vec<usize>,
}

impl Probe {
    fn pick(&self, d: usize) -> usize {
        self.picks.get(d).copied().unwrap_or(0)
    }

    fn note(&mut self, key: &str) {
        if !self.keys.iter().any(|k| k == key) {
            self.keys.push(key.to_string());
        }
    }
}

impl Source for Probe {
    fn take(&mut self, key: &str, neutral: &'static str) -> Res<(String, Option<usize>)> {
        self.note(key);
        Ok((neutral.to_string(), None))
    }

    fn is_none(&mut self, key: &str) -> Res<bool> {
        self.note(key);
        Ok(false)
    }

    fn variant(&mut self, key: &str, variants: &'static [&'static str]) -> Res<&'static str> {
        self.note(key);
        let pick = self
            .pick(self.met.len())
            .min(variants.len().saturating_sub(1));
        self.met.push(variants.len());
        variants.get(pick).copied().ok_or_else(|| lacks(key))
    }
}

/// Reads the value at `key` (and its fields or parameters under `key.`) from a [`Source`].
struct Reader<'s, S> {
    src: &'s mut S,
    key: String,
    /// The value sits inside an `Option`, whose other spelling is `none`.
    optional: bool,
}

impl<'s, S: Source> Reader<'s, S> {
    fn new(src: &'s mut S, key: String) -> Self {
        Reader {
            src,
            key,
            optional: false,
        }
    }

    /// The value at the key, parsed as `T` (surrounding spaces aside) and passing `ok`; `what`
    /// names a valid value in the error.
    fn parse<T: std::str::FromStr>(&mut self, what: &str, ok: fn(&T) -> bool) -> Res<T> {
        let neutral = if what.starts_with('`') { "false" } else { "0" };
        let (v, line) = self.src.take(&self.key, neutral)?;
        match v.trim().parse::<T>() {
            Ok(x) if ok(&x) => Ok(x),
            _ => {
                let none = if self.optional {
                    "neither `none` nor"
                } else {
                    "not"
                };
                let (key, v) = (&self.key, show(&v));
                Err(FlatError(format!(
                    "{}{key}: {v} is {none} {what}",
                    at(line)
                )))
            }
        }
    }

    fn fields(&mut self, fields: &'static [&'static str]) -> Fields<'_, S> {
        Fields {
            src: self.src,
            key: self.key.clone(),
            fields,
            next: 0,
        }
    }
}

/// Deserializer methods for values parsed from their text.
macro_rules! parse_as {
    ($($method:ident => $visit:ident: $ty:ty, $what:literal, $ok:expr;)+) => {
        $(fn $method<V: Visitor<'de>>(mut self, visitor: V) -> Res<V::Value> {
            visitor.$visit(self.parse::<$ty>($what, $ok)?)
        })+
    };
}

impl<'de, S: Source> de::Deserializer<'de> for Reader<'_, S> {
    type Error = FlatError;

    parse_as! {
        deserialize_bool => visit_bool: bool, "`true` or `false`", |_| true;
        deserialize_i8 => visit_i8: i8, "an integer", |_| true;
        deserialize_i16 => visit_i16: i16, "an integer", |_| true;
        deserialize_i32 => visit_i32: i32, "an integer", |_| true;
        deserialize_i64 => visit_i64: i64, "an integer", |_| true;
        deserialize_u8 => visit_u8: u8, "a non-negative integer", |_| true;
        deserialize_u16 => visit_u16: u16, "a non-negative integer", |_| true;
        deserialize_u32 => visit_u32: u32, "a non-negative integer", |_| true;
        deserialize_u64 => visit_u64: u64, "a non-negative integer", |_| true;
        deserialize_f32 => visit_f32: f32, "a finite number", |x| x.is_finite();
        deserialize_f64 => visit_f64: f64, "a finite number", |x| x.is_finite();
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Res<V::Value> {
        // Unlike other values, text keeps its surrounding spaces.
        let (v, line) = self.src.take(&self.key, "")?;
        let text = unescape(&v).map_err(|m| FlatError(format!("{}{}: {m}", at(line), self.key)));
        visitor.visit_string(text?)
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Res<V::Value> {
        self.deserialize_string(visitor)
    }

    fn deserialize_option<V: Visitor<'de>>(mut self, visitor: V) -> Res<V::Value> {
        if self.src.is_none(&self.key)? {
            visitor.visit_none()
        } else {
            self.optional = true;
            visitor.visit_some(self)
        }
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(self, _: &str, v: V) -> Res<V::Value> {
        v.visit_newtype_struct(self)
    }

    fn deserialize_struct<V: Visitor<'de>>(
        mut self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Res<V::Value> {
        visitor.visit_map(self.fields(fields))
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _: &'static str,
        variants: &'static [&'static str],
        visitor: V,
    ) -> Res<V::Value> {
        let name = self.src.variant(&self.key, variants)?;
        visitor.visit_enum(Variant { reader: self, name })
    }

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Res<V::Value> {
        unsupported("a value of unknown type")
    }

    serde::forward_to_deserialize_any! {
        i128 u128 char bytes byte_buf unit unit_struct seq tuple tuple_struct map identifier
        ignored_any
    }
}

/// The fields of a struct (or of a struct variant) at `key`, in declaration order.
struct Fields<'s, S> {
    src: &'s mut S,
    key: String,
    fields: &'static [&'static str],
    next: usize,
}

impl<'de, S: Source> de::MapAccess<'de> for Fields<'_, S> {
    type Error = FlatError;

    fn next_key_seed<K: de::DeserializeSeed<'de>>(&mut self, seed: K) -> Res<Option<K::Value>> {
        match self.fields.get(self.next) {
            Some(&f) => seed.deserialize(f.into_deserializer()).map(Some),
            None => Ok(None),
        }
    }

    fn next_value_seed<V: de::DeserializeSeed<'de>>(&mut self, seed: V) -> Res<V::Value> {
        let key = join(&self.key, self.fields[self.next]);
        self.next += 1;
        seed.deserialize(Reader::new(&mut *self.src, key))
    }
}

/// An enum value at a key: the variant named there, its parameters under `key.`.
struct Variant<'s, S> {
    reader: Reader<'s, S>,
    name: &'static str,
}

impl<'de, 's, S: Source> de::EnumAccess<'de> for Variant<'s, S> {
    type Error = FlatError;
    type Variant = Reader<'s, S>;

    fn variant_seed<T: de::DeserializeSeed<'de>>(self, seed: T) -> Res<(T::Value, Self::Variant)> {
        Ok((
            seed.deserialize(self.name.into_deserializer())?,
            self.reader,
        ))
    }
}

impl<'de, S: Source> de::VariantAccess<'de> for Reader<'_, S> {
    type Error = FlatError;

    fn unit_variant(self) -> Res<()> {
        Ok(())
    }

    fn struct_variant<V: Visitor<'de>>(
        mut self,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Res<V::Value> {
        visitor.visit_map(self.fields(fields))
    }

    fn newtype_variant_seed<T: de::DeserializeSeed<'de>>(self, _: T) -> Res<T::Value> {
        unsupported("an enum variant with an unnamed parameter")
    }

    fn tuple_variant<V: Visitor<'de>>(self, _: usize, _: V) -> Res<V::Value> {
        unsupported("an enum variant with unnamed parameters")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Connectivity, EnvConfig, GroupReward, IndividualReward, TerminalLayout};

    fn value_of(cfg: &EnvConfig, key: &str) -> String {
        let lines = lines("env", cfg).unwrap();
        lines.into_iter().find(|(k, _)| k == key).unwrap().1
    }

    #[test]
    fn enums_are_written_by_their_named_names() {
        let base = EnvConfig::default();
        for v in Connectivity::ALL {
            let cfg = EnvConfig {
                connectivity: v,
                ..base.clone()
            };
            assert_eq!(value_of(&cfg, "env.connectivity"), v.name());
        }
        for v in TerminalLayout::ALL {
            let cfg = EnvConfig {
                terminal_layout: v,
                ..base.clone()
            };
            assert_eq!(value_of(&cfg, "env.terminal_layout"), v.name());
        }
        for v in IndividualReward::ALL {
            let cfg = EnvConfig {
                individual_reward: v,
                ..base.clone()
            };
            assert_eq!(value_of(&cfg, "env.individual_reward"), v.name());
        }
        for v in GroupReward::ALL {
            let cfg = EnvConfig {
                group_reward: v,
                ..base.clone()
            };
            assert_eq!(value_of(&cfg, "env.group_reward"), v.name());
        }
    }

    #[test]
    fn keys_cover_every_variant_in_declaration_order() {
        let keys = keys::<EnvConfig>("env");
        assert_eq!(keys.len(), 28);
        assert_eq!(
            keys[..4],
            [
                "env.map_size",
                "env.n_uavs",
                "env.n_terminals",
                "env.terminal_layout"
            ]
        );
        for k in [
            "env.terminal_layout.sigma",
            "env.connectivity.weight",
            "env.connectivity.undo_penalty",
            "env.connectivity.change_penalty",
            "env.uav_slots",
            "env.placement_redraws",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k}");
        }
    }

    #[test]
    fn escape_round_trips() {
        for s in ["random", "a\\b", "x\ny\r\u{1}z", "ckpt:/tmp/ü.bin", ""] {
            assert_eq!(unescape(&escape(s)).unwrap(), s);
            assert!(!escape(s).contains('\n'));
        }
        assert!(unescape("\\q").is_err());
        assert!(unescape("\\u{zz}").is_err());
        assert!(unescape("\\u{110000}").is_err());
    }
}
