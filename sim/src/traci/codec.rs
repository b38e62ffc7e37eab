//! The TraCI wire format, with no I/O: typed values, command framing, status
//! blocks, get/set/subscribe requests and subscription-result blocks.
//!
//! Everything is big-endian. A message is a 4-byte total length (itself
//! included) followed by commands; a command is `[len: u8][id: u8][content]`,
//! or, when it does not fit in 255 bytes, `[0: u8][len: i32][id: u8][content]`
//! where `len` counts every byte of the command.
//!
//! Encoders write into a buffer and fill in length prefixes afterwards.
//! Decoders never panic: on a partial frame [`split_message`] answers `Ok(None)`
//! (more bytes needed), and inside a complete frame a short read is
//! [`DecodeError::Truncated`]. Lengths convert with checked casts.

use super::constants as tc;

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("truncated: needed {needed} more bytes at offset {offset} reading {what}")]
    Truncated {
        what: &'static str,
        offset: usize,
        needed: usize,
    },
    #[error("malformed {what} at offset {offset}: {reason}")]
    Malformed {
        what: &'static str,
        offset: usize,
        reason: String,
    },
}

/// Why a value could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("{what} of {len} does not fit the wire format")]
    TooLong { what: &'static str, len: usize },
}

/// One typed TraCI value (type byte + payload on the wire).
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    UByte(u8),
    Byte(i8),
    Int(i32),
    Double(f64),
    String(String),
    StringList(Vec<String>),
    DoubleList(Vec<f64>),
    Compound(Vec<Value>),
    Position2D { x: f64, y: f64 },
    Position3D { x: f64, y: f64, z: f64 },
    LonLat { lon: f64, lat: f64 },
    LonLatAlt { lon: f64, lat: f64, alt: f64 },
    RoadMap { edge: String, pos: f64, lane: u8 },
    Polygon(Vec<(f64, f64)>),
    Color { r: u8, g: u8, b: u8, a: u8 },
}

impl Value {
    /// The TraCI type byte of this value.
    pub fn type_id(&self) -> u8 {
        match self {
            Value::UByte(_) => tc::TYPE_UBYTE,
            Value::Byte(_) => tc::TYPE_BYTE,
            Value::Int(_) => tc::TYPE_INTEGER,
            Value::Double(_) => tc::TYPE_DOUBLE,
            Value::String(_) => tc::TYPE_STRING,
            Value::StringList(_) => tc::TYPE_STRINGLIST,
            Value::DoubleList(_) => tc::TYPE_DOUBLELIST,
            Value::Compound(_) => tc::TYPE_COMPOUND,
            Value::Position2D { .. } => tc::POSITION_2D,
            Value::Position3D { .. } => tc::POSITION_3D,
            Value::LonLat { .. } => tc::POSITION_LON_LAT,
            Value::LonLatAlt { .. } => tc::POSITION_LON_LAT_ALT,
            Value::RoadMap { .. } => tc::POSITION_ROADMAP,
            Value::Polygon(_) => tc::TYPE_POLYGON,
            Value::Color { .. } => tc::TYPE_COLOR,
        }
    }

    /// A short name of the value's type, for error messages.
    pub fn type_name(&self) -> &'static str {
        type_name(self.type_id())
    }

    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Double(v) => Some(*v),
            _ => None,
        }
    }

    pub fn as_i32(&self) -> Option<i32> {
        match self {
            Value::Int(v) => Some(*v),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(v) => Some(v),
            _ => None,
        }
    }

    pub fn into_string(self) -> Option<String> {
        match self {
            Value::String(v) => Some(v),
            _ => None,
        }
    }

    pub fn into_string_list(self) -> Option<Vec<String>> {
        match self {
            Value::StringList(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_position_2d(&self) -> Option<(f64, f64)> {
        match self {
            Value::Position2D { x, y } => Some((*x, *y)),
            _ => None,
        }
    }
}

/// The name of a TraCI type byte, for error messages.
pub fn type_name(type_id: u8) -> &'static str {
    match type_id {
        tc::TYPE_UBYTE => "ubyte",
        tc::TYPE_BYTE => "byte",
        tc::TYPE_INTEGER => "int",
        tc::TYPE_DOUBLE => "double",
        tc::TYPE_STRING => "string",
        tc::TYPE_STRINGLIST => "string list",
        tc::TYPE_DOUBLELIST => "double list",
        tc::TYPE_COMPOUND => "compound",
        tc::POSITION_2D => "2D position",
        tc::POSITION_3D => "3D position",
        tc::POSITION_LON_LAT => "lon/lat position",
        tc::POSITION_LON_LAT_ALT => "lon/lat/alt position",
        tc::POSITION_ROADMAP => "road map position",
        tc::TYPE_POLYGON => "polygon",
        tc::TYPE_COLOR => "color",
        _ => "unknown type",
    }
}

fn len_i32(what: &'static str, len: usize) -> Result<i32, EncodeError> {
    i32::try_from(len).map_err(|_| EncodeError::TooLong { what, len })
}

/// A growable big-endian buffer with typed writes.
#[derive(Debug, Default, Clone)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    pub fn as_bytes(&self) -> &[u8] {
        &self.buf
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    pub fn clear(&mut self) {
        self.buf.clear();
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }

    /// A length-prefixed UTF-8 string without a type byte.
    pub fn string(&mut self, s: &str) -> Result<(), EncodeError> {
        self.i32(len_i32("string", s.len())?);
        self.buf.extend_from_slice(s.as_bytes());
        Ok(())
    }

    /// A count-prefixed list of strings without a type byte.
    pub fn string_list(&mut self, items: &[String]) -> Result<(), EncodeError> {
        self.i32(len_i32("string list", items.len())?);
        for s in items {
            self.string(s)?;
        }
        Ok(())
    }

    /// A typed value: type byte then payload.
    pub fn value(&mut self, v: &Value) -> Result<(), EncodeError> {
        self.u8(v.type_id());
        self.payload(v)
    }

    /// The payload of a value, without its type byte.
    fn payload(&mut self, v: &Value) -> Result<(), EncodeError> {
        match v {
            Value::UByte(b) => self.u8(*b),
            Value::Byte(b) => self.i8(*b),
            Value::Int(i) => self.i32(*i),
            Value::Double(d) => self.f64(*d),
            Value::String(s) => self.string(s)?,
            Value::StringList(l) => self.string_list(l)?,
            Value::DoubleList(l) => {
                self.i32(len_i32("double list", l.len())?);
                for d in l {
                    self.f64(*d);
                }
            }
            Value::Compound(items) => {
                self.i32(len_i32("compound", items.len())?);
                for item in items {
                    self.value(item)?;
                }
            }
            Value::Position2D { x, y } => {
                self.f64(*x);
                self.f64(*y);
            }
            Value::Position3D { x, y, z } => {
                self.f64(*x);
                self.f64(*y);
                self.f64(*z);
            }
            Value::LonLat { lon, lat } => {
                self.f64(*lon);
                self.f64(*lat);
            }
            Value::LonLatAlt { lon, lat, alt } => {
                self.f64(*lon);
                self.f64(*lat);
                self.f64(*alt);
            }
            Value::RoadMap { edge, pos, lane } => {
                self.string(edge)?;
                self.f64(*pos);
                self.u8(*lane);
            }
            Value::Polygon(points) => {
                match u8::try_from(points.len()) {
                    Ok(n) => self.u8(n),
                    Err(_) => {
                        self.u8(0);
                        self.i32(len_i32("polygon", points.len())?);
                    }
                }
                for (x, y) in points {
                    self.f64(*x);
                    self.f64(*y);
                }
            }
            Value::Color { r, g, b, a } => {
                self.buf.extend_from_slice(&[*r, *g, *b, *a]);
            }
        }
        Ok(())
    }

    /// Write one command: its framing (short or extended length) around the
    /// content that `body` writes. The length is filled in afterwards.
    pub fn command<F>(&mut self, command_id: u8, body: F) -> Result<(), EncodeError>
    where
        F: FnOnce(&mut Writer) -> Result<(), EncodeError>,
    {
        let start = self.buf.len();
        // Reserve the extended header [0][len i32]; shrink to short if it fits.
        self.buf.extend_from_slice(&[0, 0, 0, 0, 0]);
        self.u8(command_id);
        body(self)?;
        let content_len = self.buf.len() - start - 5; // id + content
        let short_len = content_len + 1;
        if let Ok(short) = u8::try_from(short_len) {
            self.buf[start] = short;
            self.buf.drain(start + 1..start + 5);
        } else {
            let total = len_i32("command", content_len + 5)?;
            self.buf[start + 1..start + 5].copy_from_slice(&total.to_be_bytes());
        }
        Ok(())
    }

    /// A get request: `[var][object id][optional typed parameter]`.
    pub fn get_command(
        &mut self,
        command_id: u8,
        var: u8,
        object: &str,
        param: Option<&Value>,
    ) -> Result<(), EncodeError> {
        self.command(command_id, |w| {
            w.u8(var);
            w.string(object)?;
            if let Some(p) = param {
                w.value(p)?;
            }
            Ok(())
        })
    }

    /// A set request: `[var][object id][typed value]`.
    pub fn set_command(
        &mut self,
        command_id: u8,
        var: u8,
        object: &str,
        value: &Value,
    ) -> Result<(), EncodeError> {
        self.get_command(command_id, var, object, Some(value))
    }

    /// A variable-subscription request:
    /// `[begin f64][end f64][object id][n u8][var u8 ...]`.
    pub fn subscribe_command(
        &mut self,
        command_id: u8,
        begin_s: f64,
        end_s: f64,
        object: &str,
        vars: &[u8],
    ) -> Result<(), EncodeError> {
        let n = u8::try_from(vars.len()).map_err(|_| EncodeError::TooLong {
            what: "subscription variable list",
            len: vars.len(),
        })?;
        self.command(command_id, |w| {
            w.f64(begin_s);
            w.f64(end_s);
            w.string(object)?;
            w.u8(n);
            for v in vars {
                w.u8(*v);
            }
            Ok(())
        })
    }

    /// Wrap the commands written so far into a message: prepend the 4-byte
    /// total length. Returns the finished message bytes.
    pub fn finish_message(&self) -> Result<Vec<u8>, EncodeError> {
        let total = len_i32("message", self.buf.len() + 4)?;
        let mut out = Vec::with_capacity(self.buf.len() + 4);
        out.extend_from_slice(&total.to_be_bytes());
        out.extend_from_slice(&self.buf);
        Ok(out)
    }
}

/// Split one message off the front of `buf`.
///
/// Returns `Ok(None)` when more bytes are needed, else the message body
/// (without the length prefix) and the number of bytes consumed.
pub fn split_message(buf: &[u8]) -> Result<Option<(&[u8], usize)>, DecodeError> {
    let Some(head) = buf.get(..4) else {
        return Ok(None);
    };
    let total = i32::from_be_bytes([head[0], head[1], head[2], head[3]]);
    let total = usize::try_from(total)
        .ok()
        .filter(|t| *t >= 4)
        .ok_or_else(|| DecodeError::Malformed {
            what: "message length",
            offset: 0,
            reason: format!("{total} is not a valid message length"),
        })?;
    match buf.get(4..total) {
        Some(body) => Ok(Some((body, total))),
        None => Ok(None),
    }
}

/// A cursor over bytes with typed big-endian reads.
#[derive(Debug, Clone)]
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// The status block that answers every command.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    pub command_id: u8,
    /// `RTYPE_OK`, `RTYPE_ERR` or `RTYPE_NOTIMPLEMENTED`.
    pub result: u8,
    pub description: String,
}

impl Status {
    pub fn is_ok(&self) -> bool {
        self.result == tc::RTYPE_OK
    }
}

/// One variable of a subscription result.
#[derive(Debug, Clone, PartialEq)]
pub struct SubscribedVar {
    pub var: u8,
    /// `Ok(value)`, or `Err(description)` when SUMO could not read it.
    pub value: Result<Value, String>,
}

/// A variable-subscription result block for one object.
#[derive(Debug, Clone, PartialEq)]
pub struct SubscriptionResult {
    /// The response id (`0xe0 + domain`).
    pub response_id: u8,
    pub object: String,
    pub vars: Vec<SubscribedVar>,
}

impl<'a> Reader<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Reader { buf, pos: 0 }
    }

    pub fn position(&self) -> usize {
        self.pos
    }

    pub fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    pub fn is_at_end(&self) -> bool {
        self.remaining() == 0
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], DecodeError> {
        let end = self.pos.checked_add(n).ok_or(DecodeError::Malformed {
            what,
            offset: self.pos,
            reason: "length overflows".into(),
        })?;
        match self.buf.get(self.pos..end) {
            Some(s) => {
                self.pos = end;
                Ok(s)
            }
            None => Err(DecodeError::Truncated {
                what,
                offset: self.pos,
                needed: end - self.buf.len(),
            }),
        }
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], DecodeError> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.array::<1>("ubyte")?[0])
    }

    pub fn i8(&mut self) -> Result<i8, DecodeError> {
        Ok(i8::from_be_bytes(self.array::<1>("byte")?))
    }

    pub fn i32(&mut self) -> Result<i32, DecodeError> {
        Ok(i32::from_be_bytes(self.array::<4>("int")?))
    }

    pub fn f64(&mut self) -> Result<f64, DecodeError> {
        Ok(f64::from_be_bytes(self.array::<8>("double")?))
    }

    /// A non-negative count or length, checked against the bytes left so
    /// that a corrupt count cannot make us allocate gigabytes.
    fn count(&mut self, what: &'static str, min_item_bytes: usize) -> Result<usize, DecodeError> {
        let offset = self.pos;
        let n = self.i32()?;
        let n = usize::try_from(n).map_err(|_| DecodeError::Malformed {
            what,
            offset,
            reason: format!("negative count {n}"),
        })?;
        let need = n.saturating_mul(min_item_bytes);
        if need > self.remaining() {
            return Err(DecodeError::Truncated {
                what,
                offset: self.pos,
                needed: need - self.remaining(),
            });
        }
        Ok(n)
    }

    pub fn string(&mut self) -> Result<String, DecodeError> {
        let n = self.count("string length", 1)?;
        let offset = self.pos;
        let bytes = self.take(n, "string")?;
        String::from_utf8(bytes.to_vec()).map_err(|e| DecodeError::Malformed {
            what: "string",
            offset,
            reason: e.to_string(),
        })
    }

    pub fn string_list(&mut self) -> Result<Vec<String>, DecodeError> {
        let n = self.count("string list length", 4)?;
        (0..n).map(|_| self.string()).collect()
    }

    /// A typed value: type byte then payload.
    pub fn value(&mut self) -> Result<Value, DecodeError> {
        self.value_at_depth(0)
    }

    fn value_at_depth(&mut self, depth: usize) -> Result<Value, DecodeError> {
        let offset = self.pos;
        let type_id = self.u8()?;
        Ok(match type_id {
            tc::TYPE_UBYTE => Value::UByte(self.u8()?),
            tc::TYPE_BYTE => Value::Byte(self.i8()?),
            tc::TYPE_INTEGER => Value::Int(self.i32()?),
            tc::TYPE_DOUBLE => Value::Double(self.f64()?),
            tc::TYPE_STRING => Value::String(self.string()?),
            tc::TYPE_STRINGLIST => Value::StringList(self.string_list()?),
            tc::TYPE_DOUBLELIST => {
                let n = self.count("double list length", 8)?;
                Value::DoubleList((0..n).map(|_| self.f64()).collect::<Result<_, _>>()?)
            }
            tc::TYPE_COMPOUND => {
                if depth >= 16 {
                    return Err(DecodeError::Malformed {
                        what: "compound",
                        offset,
                        reason: "nested more than 16 levels".into(),
                    });
                }
                let n = self.count("compound length", 2)?;
                Value::Compound(
                    (0..n)
                        .map(|_| self.value_at_depth(depth + 1))
                        .collect::<Result<_, _>>()?,
                )
            }
            tc::POSITION_2D => Value::Position2D {
                x: self.f64()?,
                y: self.f64()?,
            },
            tc::POSITION_3D => Value::Position3D {
                x: self.f64()?,
                y: self.f64()?,
                z: self.f64()?,
            },
            tc::POSITION_LON_LAT => Value::LonLat {
                lon: self.f64()?,
                lat: self.f64()?,
            },
            tc::POSITION_LON_LAT_ALT => Value::LonLatAlt {
                lon: self.f64()?,
                lat: self.f64()?,
                alt: self.f64()?,
            },
            tc::POSITION_ROADMAP => Value::RoadMap {
                edge: self.string()?,
                pos: self.f64()?,
                lane: self.u8()?,
            },
            tc::TYPE_POLYGON => {
                let short = self.u8()?;
                let n = if short == 0 {
                    self.count("polygon length", 16)?
                } else {
                    usize::from(short)
                };
                let mut points = Vec::with_capacity(n.min(self.remaining() / 16));
                for _ in 0..n {
                    points.push((self.f64()?, self.f64()?));
                }
                Value::Polygon(points)
            }
            tc::TYPE_COLOR => {
                let [r, g, b, a] = self.array::<4>("color")?;
                Value::Color { r, g, b, a }
            }
            other => {
                return Err(DecodeError::Malformed {
                    what: "value",
                    offset,
                    reason: format!("unknown type byte 0x{other:02x}"),
                })
            }
        })
    }

    /// Read a command header; returns `(command id, reader over the content)`
    /// and moves past the whole command.
    pub fn command(&mut self) -> Result<(u8, Reader<'a>), DecodeError> {
        let offset = self.pos;
        let short = self.u8()?;
        let (len, header) = if short == 0 {
            let len = self.i32()?;
            let len = usize::try_from(len).map_err(|_| DecodeError::Malformed {
                what: "command length",
                offset,
                reason: format!("negative length {len}"),
            })?;
            (len, 5)
        } else {
            (usize::from(short), 1)
        };
        if len < header + 1 {
            return Err(DecodeError::Malformed {
                what: "command length",
                offset,
                reason: format!("length {len} is shorter than its header"),
            });
        }
        let id = self.u8()?;
        let content = self.take(len - header - 1, "command content")?;
        Ok((id, Reader::new(content)))
    }

    /// Read a status block (`[len][cmd id][result][description]`).
    pub fn status(&mut self) -> Result<Status, DecodeError> {
        let (command_id, mut r) = self.command()?;
        let result = r.u8()?;
        let description = r.string()?;
        Ok(Status {
            command_id,
            result,
            description,
        })
    }

    /// Read a variable-subscription result block:
    /// `[len][response id][object id][n u8]([var u8][status u8][typed value])*`.
    /// A var whose status is not OK carries a typed string description.
    pub fn subscription_result(&mut self) -> Result<SubscriptionResult, DecodeError> {
        let (response_id, mut r) = self.command()?;
        let object = r.string()?;
        let n = r.u8()?;
        let mut vars = Vec::with_capacity(usize::from(n));
        for _ in 0..n {
            let var = r.u8()?;
            let status = r.u8()?;
            let offset = r.position();
            let v = r.value()?;
            let value = if status == tc::RTYPE_OK {
                Ok(v)
            } else {
                match v {
                    Value::String(s) => Err(s),
                    other => {
                        return Err(DecodeError::Malformed {
                            what: "subscription error",
                            offset,
                            reason: format!(
                                "expected a string description, got {}",
                                other.type_name()
                            ),
                        })
                    }
                }
            };
            vars.push(SubscribedVar { var, value });
        }
        Ok(SubscriptionResult {
            response_id,
            object,
            vars,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(v: Value) {
        let mut w = Writer::new();
        w.value(&v).unwrap();
        let bytes = w.into_bytes();
        let mut r = Reader::new(&bytes);
        assert_eq!(r.value().unwrap(), v);
        assert!(r.is_at_end());
        // Every strict prefix is truncated, never a panic or a wrong value.
        for cut in 0..bytes.len() {
            assert!(Reader::new(&bytes[..cut]).value().is_err(), "prefix {cut}");
        }
    }

    #[test]
    fn every_value_type_round_trips() {
        round_trip(Value::UByte(255));
        round_trip(Value::Byte(-3));
        round_trip(Value::Int(-123_456));
        round_trip(Value::Double(f64::MIN_POSITIVE));
        round_trip(Value::Double(-0.0));
        round_trip(Value::String("véhicule_1".into()));
        round_trip(Value::String(String::new()));
        round_trip(Value::StringList(vec!["a".into(), "".into(), "ccc".into()]));
        round_trip(Value::DoubleList(vec![1.5, -2.25, 1e300]));
        round_trip(Value::Compound(vec![
            Value::Double(3.0),
            Value::Compound(vec![Value::Byte(1), Value::String("e".into())]),
        ]));
        round_trip(Value::Position2D { x: 1.25, y: -9.5 });
        round_trip(Value::Position3D {
            x: 1.0,
            y: 2.0,
            z: 3.0,
        });
        round_trip(Value::LonLat {
            lon: 13.4,
            lat: 52.5,
        });
        round_trip(Value::LonLatAlt {
            lon: 13.4,
            lat: 52.5,
            alt: 34.0,
        });
        round_trip(Value::RoadMap {
            edge: "e1".into(),
            pos: 12.5,
            lane: 2,
        });
        round_trip(Value::Polygon(vec![(0.0, 0.0), (1.0, 2.0)]));
        round_trip(Value::Polygon(
            (0..300).map(|i| (f64::from(i), 0.5)).collect(),
        ));
        round_trip(Value::Color {
            r: 1,
            g: 2,
            b: 3,
            a: 4,
        });
    }

    #[test]
    fn short_and_extended_command_framing() {
        let mut w = Writer::new();
        w.set_command(0xc4, 0x40, "veh0", &Value::Double(5.0))
            .unwrap();
        let long_id = "x".repeat(300);
        w.get_command(0xa4, 0x42, &long_id, None).unwrap();
        let bytes = w.into_bytes();
        // short: len = 1 + 1 + 1 + (4 + 4) + 9 = 20
        assert_eq!(bytes[0], 20);
        assert_eq!(bytes[1], 0xc4);
        let mut r = Reader::new(&bytes);
        let (id, mut c) = r.command().unwrap();
        assert_eq!(id, 0xc4);
        assert_eq!(c.u8().unwrap(), 0x40);
        assert_eq!(c.string().unwrap(), "veh0");
        assert_eq!(c.value().unwrap(), Value::Double(5.0));
        // extended: [0][len i32][id]
        assert_eq!(bytes[20], 0);
        let (id, mut c) = r.command().unwrap();
        assert_eq!(id, 0xa4);
        assert_eq!(c.u8().unwrap(), 0x42);
        assert_eq!(c.string().unwrap(), long_id);
        assert!(r.is_at_end());
    }

    #[test]
    fn split_message_waits_for_more_bytes() {
        let mut w = Writer::new();
        w.command(tc::CMD_GETVERSION, |_| Ok(())).unwrap();
        let msg = w.finish_message().unwrap();
        assert_eq!(msg, vec![0, 0, 0, 6, 2, 0]);
        for cut in 0..msg.len() {
            assert_eq!(split_message(&msg[..cut]).unwrap(), None);
        }
        let (body, used) = split_message(&msg).unwrap().unwrap();
        assert_eq!(body, &[2, 0]);
        assert_eq!(used, 6);
        assert!(split_message(&[0xff, 0, 0, 0]).is_err());
        assert!(split_message(&[0, 0, 0, 3]).is_err());
    }

    #[test]
    fn huge_counts_are_rejected_without_allocating() {
        let bytes = [tc::TYPE_STRINGLIST, 0x7f, 0xff, 0xff, 0xff];
        assert!(matches!(
            Reader::new(&bytes).value(),
            Err(DecodeError::Truncated { .. })
        ));
        let neg = [tc::TYPE_STRING, 0xff, 0xff, 0xff, 0xfe];
        assert!(matches!(
            Reader::new(&neg).value(),
            Err(DecodeError::Malformed { .. })
        ));
    }

    #[test]
    fn subscription_result_with_error_var() {
        let mut w = Writer::new();
        w.command(0xe4, |w| {
            w.string("v1")?;
            w.u8(2);
            w.u8(0x40);
            w.u8(tc::RTYPE_OK);
            w.value(&Value::Double(13.9))?;
            w.u8(0x42);
            w.u8(tc::RTYPE_ERR);
            w.value(&Value::String("no position".into()))
        })
        .unwrap();
        let bytes = w.into_bytes();
        let res = Reader::new(&bytes).subscription_result().unwrap();
        assert_eq!(res.object, "v1");
        assert_eq!(res.vars[0].value, Ok(Value::Double(13.9)));
        assert_eq!(res.vars[1].value, Err("no position".to_string()));
    }
}
