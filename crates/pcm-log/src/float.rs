//! Explicit JSON encoding of non-finite `f64` values.
//!
//! JSON has no NaN or infinity, and `serde_json` writes them as `null`, which would silently turn
//! a diverged loss or a NaN command into "no value". Every `f64` field of every pcm message is
//! therefore written through this module:
//!
//! | value            | JSON                  |
//! |------------------|-----------------------|
//! | finite `x`       | the number `x`        |
//! | NaN (any sign)   | the string `"NaN"`       |
//! | +∞               | the string `"Infinity"`  |
//! | −∞               | the string `"-Infinity"` |
//!
//! The channel schemas (see [`crate::channels`]) allow exactly "a number, or one of these three
//! strings" for every float field ([`number_schema`]), and reading accepts the same, so a round
//! trip is lossless (apart from NaN payload bits). Python users decode with
//! `float(v)`, which understands all three strings.

use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::ser::{SerializeMap, SerializeSeq, Serializer};
use std::collections::BTreeMap;
use std::fmt;

/// The string written for a NaN.
pub const NAN: &str = "NaN";
/// The string written for +∞.
pub const POS_INF: &str = "Infinity";
/// The string written for −∞.
pub const NEG_INF: &str = "-Infinity";

/// The JSON text of a non-finite value, or `None` for a finite one.
pub fn non_finite_name(x: f64) -> Option<&'static str> {
    if x.is_nan() {
        Some(NAN)
    } else if x == f64::INFINITY {
        Some(POS_INF)
    } else if x == f64::NEG_INFINITY {
        Some(NEG_INF)
    } else {
        None
    }
}

/// The value named by one of [`NAN`], [`POS_INF`], [`NEG_INF`], or `None` for any other string.
pub fn parse_non_finite(s: &str) -> Option<f64> {
    match s {
        NAN => Some(f64::NAN),
        POS_INF => Some(f64::INFINITY),
        NEG_INF => Some(f64::NEG_INFINITY),
        _ => None,
    }
}

/// The JSON Schema of one float field: a number, or one of the three non-finite strings.
pub fn number_schema() -> serde_json::Value {
    serde_json::json!({
        "oneOf": [
            { "type": "number" },
            { "type": "string", "enum": [NAN, POS_INF, NEG_INF] }
        ]
    })
}

/// A JSON value for `x`: a number when finite, else the string naming it.
pub fn to_json(x: f64) -> serde_json::Value {
    match non_finite_name(x) {
        Some(s) => serde_json::Value::String(s.to_owned()),
        None => serde_json::Number::from_f64(x)
            .map(serde_json::Value::Number)
            .unwrap_or_else(|| serde_json::Value::String(NAN.to_owned())),
    }
}

/// Serialise one `f64` (finite as a number, non-finite as a string).
pub fn ser_f64<S: Serializer>(x: f64, s: S) -> Result<S::Ok, S::Error> {
    match non_finite_name(x) {
        Some(name) => s.serialize_str(name),
        None => s.serialize_f64(x),
    }
}

struct F64Visitor;

impl Visitor<'_> for F64Visitor {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(
            f,
            "a number or one of \"{NAN}\", \"{POS_INF}\", \"{NEG_INF}\""
        )
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        parse_non_finite(v).ok_or_else(|| E::invalid_value(de::Unexpected::Str(v), &self))
    }
}

/// Deserialise one `f64` written by [`ser_f64`].
pub fn de_f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    d.deserialize_any(F64Visitor)
}

/// A `f64` wrapper whose serde form is that of [`ser_f64`]/[`de_f64`] (used inside containers).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wrapped(f64);

impl serde::Serialize for Wrapped {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        ser_f64(self.0, s)
    }
}

impl<'de> serde::Deserialize<'de> for Wrapped {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        de_f64(d).map(Wrapped)
    }
}

/// `#[serde(with = "crate::float::scalar")]` for an `f64` field.
pub mod scalar {
    use super::*;

    /// Serialise (see [`super::ser_f64`]).
    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        ser_f64(*x, s)
    }

    /// Deserialise (see [`super::de_f64`]).
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        de_f64(d)
    }
}

/// `#[serde(with = "crate::float::option")]` for an `Option<f64>` field (`None` is skipped by
/// `skip_serializing_if`; it is never written as `null` for a NaN).
pub mod option {
    use super::*;

    /// Serialise `Some(x)` as [`super::ser_f64`] would, `None` as a unit.
    pub fn serialize<S: Serializer>(x: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match x {
            Some(v) => ser_f64(*v, s),
            None => s.serialize_none(),
        }
    }

    /// Deserialise a present field.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        de_f64(d).map(Some)
    }
}

/// `#[serde(with = "crate::float::array")]` for a `[f64; N]` field.
pub mod array {
    use super::*;

    /// Serialise as a JSON array of [`super::ser_f64`] values.
    pub fn serialize<S: Serializer, const N: usize>(x: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(N))?;
        for v in x {
            seq.serialize_element(&Wrapped(*v))?;
        }
        seq.end()
    }

    struct ArrVisitor<const N: usize>;

    impl<'de, const N: usize> Visitor<'de> for ArrVisitor<N> {
        type Value = [f64; N];
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            write!(f, "an array of {N} numbers")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; N], A::Error> {
            let mut out = [0.0; N];
            for (i, slot) in out.iter_mut().enumerate() {
                let Wrapped(v) = seq
                    .next_element()?
                    .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                *slot = v;
            }
            if seq.next_element::<Wrapped>()?.is_some() {
                return Err(de::Error::invalid_length(N + 1, &self));
            }
            Ok(out)
        }
    }

    /// Deserialise exactly `N` values.
    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<[f64; N], D::Error> {
        d.deserialize_seq(ArrVisitor::<N>)
    }
}

/// `#[serde(with = "crate::float::map")]` for a `BTreeMap<String, f64>` field.
pub mod map {
    use super::*;

    /// Serialise as a JSON object of [`super::ser_f64`] values.
    pub fn serialize<S: Serializer>(m: &BTreeMap<String, f64>, s: S) -> Result<S::Ok, S::Error> {
        let mut out = s.serialize_map(Some(m.len()))?;
        for (k, v) in m {
            out.serialize_entry(k, &Wrapped(*v))?;
        }
        out.end()
    }

    struct MapVisitor;

    impl<'de> Visitor<'de> for MapVisitor {
        type Value = BTreeMap<String, f64>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            write!(f, "an object of named numbers")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some((k, Wrapped(v))) = m.next_entry::<String, Wrapped>()? {
                out.insert(k, v);
            }
            Ok(out)
        }
    }

    /// Deserialise.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<BTreeMap<String, f64>, D::Error> {
        d.deserialize_map(MapVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize, Debug)]
    struct T {
        #[serde(with = "scalar")]
        a: f64,
        #[serde(with = "array")]
        b: [f64; 3],
        #[serde(with = "map")]
        c: BTreeMap<String, f64>,
    }

    #[test]
    fn non_finite_values_are_strings_and_round_trip() {
        let mut c = BTreeMap::new();
        c.insert("loss".to_owned(), f64::NAN);
        c.insert("kl".to_owned(), 0.25);
        let t = T {
            a: f64::INFINITY,
            b: [1.5, f64::NEG_INFINITY, f64::NAN],
            c,
        };
        let s = serde_json::to_string(&t).unwrap();
        assert!(!s.contains("null"), "{s}");
        assert_eq!(
            s,
            r#"{"a":"Infinity","b":[1.5,"-Infinity","NaN"],"c":{"kl":0.25,"loss":"NaN"}}"#
        );
        let back: T = serde_json::from_str(&s).unwrap();
        assert_eq!(back.a, f64::INFINITY);
        assert_eq!(back.b[0], 1.5);
        assert_eq!(back.b[1], f64::NEG_INFINITY);
        assert!(back.b[2].is_nan());
        assert!(back.c["loss"].is_nan());
        assert_eq!(back.c["kl"], 0.25);
    }

    #[test]
    fn bad_values_are_rejected() {
        assert!(serde_json::from_str::<T>(r#"{"a":"nan","b":[1,2,3],"c":{}}"#).is_err());
        assert!(serde_json::from_str::<T>(r#"{"a":null,"b":[1,2,3],"c":{}}"#).is_err());
        assert!(serde_json::from_str::<T>(r#"{"a":1,"b":[1,2],"c":{}}"#).is_err());
        assert!(serde_json::from_str::<T>(r#"{"a":1,"b":[1,2,3,4],"c":{}}"#).is_err());
        let ok: T = serde_json::from_str(r#"{"a":3,"b":[1,2,3],"c":{"x":-1}}"#).unwrap();
        assert_eq!(ok.a, 3.0);
    }

    #[test]
    fn to_json_matches_serialiser() {
        assert_eq!(to_json(2.5), serde_json::json!(2.5));
        assert_eq!(to_json(f64::NAN), serde_json::json!("NaN"));
        assert_eq!(to_json(f64::NEG_INFINITY), serde_json::json!("-Infinity"));
        assert_eq!(parse_non_finite("Infinity"), Some(f64::INFINITY));
        assert_eq!(parse_non_finite("inf"), None);
    }
}
