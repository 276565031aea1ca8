//! Gate and score parameters straight from Python objects into the crate's
//! config structs (through serde), without JSON in between: JSON has no NaN
//! and no infinity, so `Uail(eta=inf)` ("never hands over" in the crate)
//! could not cross, and a NaN became a syntax error at some column. Here a
//! NaN is refused naming its parameter, an infinity reaches the crate's own
//! checks, a float never becomes an integer field, an integer outside 64
//! bits is refused naming its parameter, and every type error says which
//! parameter it is about.

use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use serde::de::value::{Error as DeError, MapAccessDeserializer, SeqDeserializer};
use serde::de::{self, DeserializeSeed, IntoDeserializer, Visitor};
use serde::forward_to_deserialize_any;

use crate::UailError;

/// One parameter value as Python gave it.
#[derive(Debug, Clone, PartialEq)]
pub enum Param {
    None,
    Bool(bool),
    Int(i64),
    UInt(u64),
    Float(f64),
    Str(String),
    List(Vec<Param>),
    Map(Vec<(String, Param)>),
}

impl Param {
    /// Whether this is an empty dict (no parameters).
    pub fn is_empty_map(&self) -> bool {
        matches!(self, Param::Map(m) if m.is_empty())
    }

    fn kind(&self) -> &'static str {
        match self {
            Param::None => "None",
            Param::Bool(_) => "a bool",
            Param::Int(_) | Param::UInt(_) => "an int",
            Param::Float(_) => "a float",
            Param::Str(_) => "a str",
            Param::List(_) => "a list",
            Param::Map(_) => "a dict",
        }
    }
}

/// Reads the Python value `obj` of parameter `path` (`"eta"`, `"heading.period"`).
pub fn from_py(obj: &Bound<'_, PyAny>, path: &str) -> PyResult<Param> {
    if obj.is_none() {
        return Ok(Param::None);
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(Param::Bool(obj.extract()?));
    }
    if obj.is_instance_of::<PyInt>() {
        return int(obj, path);
    }
    if obj.is_instance_of::<PyFloat>() {
        return float(obj.extract()?, path);
    }
    if obj.is_instance_of::<PyString>() {
        return Ok(Param::Str(obj.extract()?));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut entries = Vec::with_capacity(d.len());
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| {
                PyTypeError::new_err(format!(
                    "parameter names must be str, got {} in `{path}`",
                    k.repr().map_or_else(|_| "?".into(), |r| r.to_string())
                ))
            })?;
            let sub = if path.is_empty() {
                key.clone()
            } else {
                format!("{path}.{key}")
            };
            entries.push((key, from_py(&v, &sub)?));
        }
        return Ok(Param::Map(entries));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, v) in obj.try_iter()?.enumerate() {
            items.push(from_py(&v?, &format!("{path}[{i}]"))?);
        }
        return Ok(Param::List(items));
    }
    // numpy scalars: integers have __index__, numpy.bool_ is neither int nor
    // float, floating types have __float__.
    let type_name = obj.get_type().name()?.to_string();
    if type_name == "bool" || type_name == "bool_" {
        if let Ok(b) = obj.extract::<bool>() {
            return Ok(Param::Bool(b));
        }
    }
    if obj.hasattr("__index__")? {
        let index = obj.py().import("operator")?.call_method1("index", (obj,))?;
        return int(&index, path);
    }
    if obj.hasattr("__float__")? && !type_name.contains("complex") {
        return float(obj.call_method0("__float__")?.extract()?, path);
    }
    Err(PyTypeError::new_err(format!(
        "parameter `{path}` must be a number, bool, str, list or dict, got {type_name}"
    )))
}

fn int(obj: &Bound<'_, PyAny>, path: &str) -> PyResult<Param> {
    if let Ok(v) = obj.extract::<u64>() {
        return Ok(Param::UInt(v));
    }
    if let Ok(v) = obj.extract::<i64>() {
        return Ok(Param::Int(v));
    }
    Err(UailError::new_err(format!(
        "invalid parameter `{path}` = {}: out of the 64-bit integer range",
        obj.str().map_or_else(|_| "?".into(), |s| s.to_string())
    )))
}

fn float(v: f64, path: &str) -> PyResult<Param> {
    if v.is_nan() {
        return Err(UailError::new_err(format!(
            "invalid parameter `{path}` = nan: a parameter must be a number, not NaN"
        )));
    }
    Ok(Param::Float(v))
}

/// Deserializes the config `T` of `kind` from the Python parameters `obj`.
pub fn config<T: de::DeserializeOwned>(kind: &str, params: &Param) -> PyResult<T> {
    T::deserialize(params.clone())
        .map_err(|e| UailError::new_err(format!("{kind} parameters: {e}")))
}

impl<'de> IntoDeserializer<'de, DeError> for Param {
    type Deserializer = Self;

    fn into_deserializer(self) -> Self {
        self
    }
}

/// The entries of a dict, each value's errors prefixed with its key.
struct Entries {
    iter: std::vec::IntoIter<(String, Param)>,
    pending: Option<(String, Param)>,
}

impl<'de> de::MapAccess<'de> for Entries {
    type Error = DeError;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, DeError> {
        match self.iter.next() {
            None => Ok(None),
            Some((key, value)) => {
                let out = seed.deserialize(key.clone().into_deserializer())?;
                self.pending = Some((key, value));
                Ok(Some(out))
            }
        }
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, DeError> {
        let (key, value) = self
            .pending
            .take()
            .ok_or_else(|| de::Error::custom("a value without its key"))?;
        seed.deserialize(value)
            .map_err(|e| de::Error::custom(format!("`{key}`: {e}")))
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.iter.len())
    }
}

impl<'de> de::Deserializer<'de> for Param {
    type Error = DeError;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        match self {
            Param::None => visitor.visit_unit(),
            Param::Bool(b) => visitor.visit_bool(b),
            Param::Int(i) => visitor.visit_i64(i),
            Param::UInt(u) => visitor.visit_u64(u),
            Param::Float(f) => visitor.visit_f64(f),
            Param::Str(s) => visitor.visit_string(s),
            Param::List(items) => {
                let mut seq = SeqDeserializer::new(items.into_iter());
                let out = visitor.visit_seq(&mut seq)?;
                seq.end()?;
                Ok(out)
            }
            Param::Map(entries) => visitor.visit_map(Entries {
                iter: entries.into_iter(),
                pending: None,
            }),
        }
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        match self {
            Param::None => visitor.visit_none(),
            other => visitor.visit_some(other),
        }
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, DeError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, DeError> {
        match self {
            Param::Str(s) => visitor.visit_enum(s.into_deserializer()),
            Param::Map(entries) if entries.len() == 1 => {
                visitor.visit_enum(MapAccessDeserializer::new(Entries {
                    iter: entries.into_iter(),
                    pending: None,
                }))
            }
            other => Err(de::Error::custom(format!(
                "expected a variant name (str) or a dict of one variant, got {}",
                other.kind()
            ))),
        }
    }

    forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string
        bytes byte_buf unit unit_struct seq tuple tuple_struct map struct
        identifier ignored_any
    }
}
