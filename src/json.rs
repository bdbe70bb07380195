//! Pretty JSON text of any serde value, for the files people open with other tools: each run
//! folder's `config.json` and the report's marl-eval export. The library only writes JSON, so
//! this is a writer alone (the command line reads JSON with `serde_json`).
//!
//! The layout is serde's usual one (what `serde_json::to_string_pretty` writes, two-space
//! indents): a struct is an object of its fields in declaration order, an enum variant without
//! parameters is its name as a string, one with parameters an object `{"name": {...}}`, `None`
//! is `null`. Floats are written in Rust's shortest round-trip form with a decimal point or an
//! exponent (`5.0`, `0.0005`, `1e-8`), so that they read back with the same bits and as floats;
//! JSON has no NaN or infinity, so non-finite floats are `null`, as `serde_json` writes them.
//!
//! ```
//! # #[derive(serde::Serialize)]
//! # struct Adam { lr: f64, betas: (f64, f64) }
//! let text = sbppo::json::to_string(&Adam { lr: 5e-4, betas: (0.9, 0.999) })?;
//! assert_eq!(text, "{\n  \"lr\": 0.0005,\n  \"betas\": [\n    0.9,\n    0.999\n  ]\n}\n");
//! # Ok::<(), sbppo::Error>(())
//! ```

use crate::error::{Error, Result};
use serde::ser::{self, Impossible, Serialize};
use std::fmt::{self, Write as _};

/// `value` as pretty JSON text, ending with a newline. Fails only on a map whose keys are not
/// text or integers (JSON object keys are strings).
pub fn to_string<T: Serialize + ?Sized>(value: &T) -> Result<String> {
    let mut out = String::new();
    let before = WRITING.with(|w| w.replace(true));
    let written = value.serialize(Writer {
        out: &mut out,
        depth: 0,
    });
    WRITING.with(|w| w.set(before));
    written.map_err(|e| Error::Io(format!("cannot write JSON: {}", e.0)))?;
    out.push('\n');
    Ok(out)
}

thread_local! {
    /// Whether this thread is writing JSON text ([`to_string`]).
    static WRITING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// For `#[serde(skip_serializing_if = ...)]` on a number field added after run folders were
/// shipped: JSON text leaves it out at 0 (its default, which a missing key reads as), so that
/// every `config.json` written before it existed is still the text its configuration writes;
/// every other format (the settings, checkpoints) keeps it.
pub fn omit_zero(x: &f64) -> bool {
    *x == 0.0 && WRITING.with(std::cell::Cell::get)
}

/// A JSON writer error.
#[derive(Debug)]
struct JsonError(String);

impl fmt::Display for JsonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for JsonError {}

impl ser::Error for JsonError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        JsonError(msg.to_string())
    }
}

type Res<T> = std::result::Result<T, JsonError>;

fn quote(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if u32::from(c) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

fn newline(out: &mut String, depth: usize) {
    out.push('\n');
    out.extend(std::iter::repeat_n("  ", depth));
}

/// Writes one value at nesting `depth`.
struct Writer<'a> {
    out: &'a mut String,
    depth: usize,
}

impl<'a> Writer<'a> {
    fn float(self, v: f64, text: impl fmt::Debug) -> Res<()> {
        if v.is_finite() {
            let _ = write!(self.out, "{text:?}");
        } else {
            self.out.push_str("null");
        }
        Ok(())
    }

    /// Opens `open`; with a `variant`, inside an object `{"variant": ...}`.
    fn open(self, open: char, variant: Option<&str>) -> Compound<'a> {
        let mut depth = self.depth;
        if let Some(name) = variant {
            self.out.push('{');
            newline(self.out, depth + 1);
            quote(self.out, name);
            self.out.push_str(": ");
            depth += 1;
        }
        self.out.push(open);
        Compound {
            out: self.out,
            depth,
            empty: true,
            close: if open == '[' { ']' } else { '}' },
            wrapped: variant.is_some(),
        }
    }
}

/// Serializer methods for values written as they display.
macro_rules! display {
    ($($method:ident: $ty:ty),+) => {
        $(fn $method(self, v: $ty) -> Res<()> {
            let _ = write!(self.out, "{v}");
            Ok(())
        })+
    };
}

impl<'a> ser::Serializer for Writer<'a> {
    type Ok = ();
    type Error = JsonError;
    type SerializeSeq = Compound<'a>;
    type SerializeTuple = Compound<'a>;
    type SerializeTupleStruct = Compound<'a>;
    type SerializeTupleVariant = Compound<'a>;
    type SerializeMap = Compound<'a>;
    type SerializeStruct = Compound<'a>;
    type SerializeStructVariant = Compound<'a>;

    display!(serialize_bool: bool, serialize_i8: i8, serialize_i16: i16, serialize_i32: i32,
        serialize_i64: i64, serialize_i128: i128, serialize_u8: u8, serialize_u16: u16,
        serialize_u32: u32, serialize_u64: u64, serialize_u128: u128);

    fn serialize_f32(self, v: f32) -> Res<()> {
        self.float(f64::from(v), v)
    }
    fn serialize_f64(self, v: f64) -> Res<()> {
        self.float(v, v)
    }
    fn serialize_char(self, v: char) -> Res<()> {
        quote(self.out, v.encode_utf8(&mut [0; 4]));
        Ok(())
    }
    fn serialize_str(self, v: &str) -> Res<()> {
        quote(self.out, v);
        Ok(())
    }
    fn serialize_bytes(self, v: &[u8]) -> Res<()> {
        let mut seq = self.open('[', None);
        for b in v {
            ser::SerializeSeq::serialize_element(&mut seq, b)?;
        }
        ser::SerializeSeq::end(seq)
    }
    fn serialize_none(self) -> Res<()> {
        self.out.push_str("null");
        Ok(())
    }
    fn serialize_some<T: ?Sized + Serialize>(self, value: &T) -> Res<()> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Res<()> {
        self.serialize_none()
    }
    fn serialize_unit_struct(self, _: &'static str) -> Res<()> {
        self.serialize_none()
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, variant: &'static str) -> Res<()> {
        self.serialize_str(variant)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, v: &T) -> Res<()> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        value: &T,
    ) -> Res<()> {
        let depth = self.depth;
        self.out.push('{');
        newline(self.out, depth + 1);
        quote(self.out, variant);
        self.out.push_str(": ");
        value.serialize(Writer {
            out: self.out,
            depth: depth + 1,
        })?;
        newline(self.out, depth);
        self.out.push('}');
        Ok(())
    }
    fn serialize_seq(self, _: Option<usize>) -> Res<Compound<'a>> {
        Ok(self.open('[', None))
    }
    fn serialize_tuple(self, _: usize) -> Res<Compound<'a>> {
        Ok(self.open('[', None))
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Res<Compound<'a>> {
        Ok(self.open('[', None))
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Res<Compound<'a>> {
        Ok(self.open('[', Some(variant)))
    }
    fn serialize_map(self, _: Option<usize>) -> Res<Compound<'a>> {
        Ok(self.open('{', None))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Res<Compound<'a>> {
        Ok(self.open('{', None))
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        _: usize,
    ) -> Res<Compound<'a>> {
        Ok(self.open('{', Some(variant)))
    }
}

/// An array or object being written, one element per line.
struct Compound<'a> {
    out: &'a mut String,
    depth: usize,
    empty: bool,
    close: char,
    /// Inside a variant's `{"name": ...}`, closed after `close`.
    wrapped: bool,
}

impl Compound<'_> {
    /// Starts the next element (and, in an object, writes its key).
    fn next(&mut self, key: Option<&str>) {
        if !self.empty {
            self.out.push(',');
        }
        self.empty = false;
        newline(self.out, self.depth + 1);
        if let Some(k) = key {
            quote(self.out, k);
            self.out.push_str(": ");
        }
    }

    fn value<T: ?Sized + Serialize>(&mut self, v: &T) -> Res<()> {
        v.serialize(Writer {
            out: self.out,
            depth: self.depth + 1,
        })
    }

    fn finish(self) -> Res<()> {
        if !self.empty {
            newline(self.out, self.depth);
        }
        self.out.push(self.close);
        if self.wrapped {
            newline(self.out, self.depth - 1);
            self.out.push('}');
        }
        Ok(())
    }
}

impl ser::SerializeSeq for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, v: &T) -> Res<()> {
        self.next(None);
        self.value(v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

impl ser::SerializeTuple for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, v: &T) -> Res<()> {
        ser::SerializeSeq::serialize_element(self, v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

impl ser::SerializeTupleStruct for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, v: &T) -> Res<()> {
        ser::SerializeSeq::serialize_element(self, v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

impl ser::SerializeTupleVariant for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, v: &T) -> Res<()> {
        ser::SerializeSeq::serialize_element(self, v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

impl ser::SerializeMap for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_key<T: ?Sized + Serialize>(&mut self, key: &T) -> Res<()> {
        let k = key.serialize(KeyWriter)?;
        self.next(Some(&k));
        Ok(())
    }
    fn serialize_value<T: ?Sized + Serialize>(&mut self, v: &T) -> Res<()> {
        self.value(v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

impl ser::SerializeStruct for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, v: &T) -> Res<()> {
        self.next(Some(key));
        self.value(v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

impl ser::SerializeStructVariant for Compound<'_> {
    type Ok = ();
    type Error = JsonError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, v: &T) -> Res<()> {
        ser::SerializeStruct::serialize_field(self, key, v)
    }
    fn end(self) -> Res<()> {
        self.finish()
    }
}

/// A map key as the text of an object key: text as is, integers in decimal.
struct KeyWriter;

/// Key serializer methods for integers, written in decimal.
macro_rules! key_display {
    ($($method:ident: $ty:ty),+) => {
        $(fn $method(self, v: $ty) -> Res<String> {
            Ok(v.to_string())
        })+
    };
}

/// Key serializer methods for what cannot be an object key.
macro_rules! key_refuse {
    ($($method:ident($($arg:ty),*) -> $ret:ty;)+) => {
        $(fn $method(self, $(_: $arg),*) -> Res<$ret> {
            Err(JsonError("a JSON object key must be text or an integer".into()))
        })+
    };
}

impl ser::Serializer for KeyWriter {
    type Ok = String;
    type Error = JsonError;
    type SerializeSeq = Impossible<String, JsonError>;
    type SerializeTuple = Impossible<String, JsonError>;
    type SerializeTupleStruct = Impossible<String, JsonError>;
    type SerializeTupleVariant = Impossible<String, JsonError>;
    type SerializeMap = Impossible<String, JsonError>;
    type SerializeStruct = Impossible<String, JsonError>;
    type SerializeStructVariant = Impossible<String, JsonError>;

    key_display!(serialize_i8: i8, serialize_i16: i16, serialize_i32: i32, serialize_i64: i64,
        serialize_u8: u8, serialize_u16: u16, serialize_u32: u32, serialize_u64: u64);

    fn serialize_str(self, v: &str) -> Res<String> {
        Ok(v.to_string())
    }
    fn serialize_char(self, v: char) -> Res<String> {
        Ok(v.to_string())
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, v: &'static str) -> Res<String> {
        Ok(v.to_string())
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        v: &T,
    ) -> Res<String> {
        v.serialize(self)
    }
    fn serialize_some<T: ?Sized + Serialize>(self, v: &T) -> Res<String> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Res<String> {
        Err(JsonError(
            "a JSON object key must be text or an integer".into(),
        ))
    }

    key_refuse! {
        serialize_bool(bool) -> String;
        serialize_f32(f32) -> String;
        serialize_f64(f64) -> String;
        serialize_bytes(&[u8]) -> String;
        serialize_none() -> String;
        serialize_unit() -> String;
        serialize_unit_struct(&'static str) -> String;
        serialize_seq(Option<usize>) -> Self::SerializeSeq;
        serialize_tuple(usize) -> Self::SerializeTuple;
        serialize_tuple_struct(&'static str, usize) -> Self::SerializeTupleStruct;
        serialize_tuple_variant(&'static str, u32, &'static str, usize) -> Self::SerializeTupleVariant;
        serialize_map(Option<usize>) -> Self::SerializeMap;
        serialize_struct(&'static str, usize) -> Self::SerializeStruct;
        serialize_struct_variant(&'static str, u32, &'static str, usize) -> Self::SerializeStructVariant;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Serialize;
    use std::collections::BTreeMap;

    #[derive(Serialize)]
    enum Mode {
        Off,
        Weighted { weight: f64 },
        Pair(u8, u8),
        Wrapped(i32),
    }

    #[derive(Serialize)]
    struct All {
        text: String,
        none: Option<u8>,
        some: Option<f32>,
        modes: Vec<Mode>,
        empty: Vec<u8>,
        map: BTreeMap<u32, f64>,
        nan: f64,
    }

    #[test]
    fn every_shape_has_its_json_form() {
        let v = All {
            text: "a\"b\\c\n\u{1}".into(),
            none: None,
            some: Some(0.1),
            modes: vec![
                Mode::Off,
                Mode::Weighted { weight: 5.0 },
                Mode::Pair(1, 2),
                Mode::Wrapped(-3),
            ],
            empty: vec![],
            map: BTreeMap::from([(7, 1e-8), (8, 2e20)]),
            nan: f64::NAN,
        };
        let expected = r#"{
  "text": "a\"b\\c\n\u0001",
  "none": null,
  "some": 0.1,
  "modes": [
    "Off",
    {
      "Weighted": {
        "weight": 5.0
      }
    },
    {
      "Pair": [
        1,
        2
      ]
    },
    {
      "Wrapped": -3
    }
  ],
  "empty": [],
  "map": {
    "7": 1e-8,
    "8": 2e20
  },
  "nan": null
}
"#;
        assert_eq!(to_string(&v).unwrap(), expected);
    }

    #[test]
    fn floats_keep_their_bits() {
        for x in [
            0.1,
            5e-4,
            1.0 / 3.0,
            f64::MIN_POSITIVE,
            1e300,
            -0.0,
            123456789.125,
        ] {
            let text = to_string(&x).unwrap();
            assert_eq!(text.trim().parse::<f64>().unwrap().to_bits(), x.to_bits());
            assert!(text.contains(['.', 'e']), "{text}");
        }
    }

    #[test]
    fn a_map_with_struct_keys_is_refused() {
        #[derive(Serialize, PartialEq, Eq, PartialOrd, Ord)]
        struct K {
            a: u8,
        }
        let m = BTreeMap::from([(K { a: 1 }, 2)]);
        assert!(to_string(&m).is_err());
    }
}
