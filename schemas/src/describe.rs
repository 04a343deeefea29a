//! ROS 2 message definitions (`ros2msg`) of the schema types, derived from their serde layout.
//!
//! A recording (`swarm record`) stores every message as CDR, the serialisation ROS 2 and
//! Foxglove read, with its definition as the channel's schema, so that any MCAP tool decodes it
//! (`mcap-ros2-support` in Python, Foxglove's raw message panel). The definitions are not written
//! by hand: [`ros2msg`] serialises an exemplar value through a serializer that records field names
//! and types instead of bytes, so a field added to a schema type changes its definition with it.
//! Fixed arrays (`[T; N]`) are `T[N]`, `FixedVec`s are unbounded sequences `T[]` (CDR writes their
//! length), nested structs are `swarm/Name` types appended after a separator line.

use serde::ser::{self, Serialize};

use crate::topics::MessageKind;
use crate::*;

/// The package name of the definitions: types are `swarm/msg/<Name>`.
pub const PACKAGE: &str = "swarm";

/// The schema name of `kind` in a recording, e.g. `swarm/msg/LaserScan`.
pub fn schema_name(kind: MessageKind) -> String {
    format!("{PACKAGE}/msg/{}", kind.name())
}

/// The `ros2msg` definition of `kind` (the top-level fields, then every nested type).
pub fn ros2msg(kind: MessageKind) -> String {
    let traced = match kind {
        MessageKind::LaserScan => {
            let mut m = LaserScan::default();
            let _ = (m.ranges.push(0.0), m.intensities.push(0.0), m.flags.push(0));
            trace(&m)
        }
        MessageKind::PointScan => {
            let mut m = PointScan::default();
            let _ = m.points.push(ScanPoint::default());
            trace(&m)
        }
        MessageKind::LineScan => {
            let mut m = LineScan::default();
            let _ = (m.segments.push(SegmentRange::default()), m.lines.push(LineSegment::default()));
            trace(&m)
        }
        MessageKind::CandidateSet => {
            let mut m = CandidateSet::default();
            let _ = (m.candidates.push(VehicleCandidate::default()), m.structures.push(LineSegment::default()));
            trace(&m)
        }
        MessageKind::DetectionSet => {
            let mut m = DetectionSet::default();
            let mut d = Detection::default();
            let _ = d.contributors.push(0);
            let _ = m.detections.push(d);
            trace(&m)
        }
        MessageKind::ClockState => trace(&ClockState::default()),
        MessageKind::LinkStatus => {
            let mut m = LinkStatus::default();
            let _ = m.peers.push(LinkPeerStats::default());
            trace(&m)
        }
        MessageKind::GateStatus => {
            let mut m = GateStatus::default();
            let _ = m.streams.push(StreamGateCounts::default());
            trace(&m)
        }
        MessageKind::StageStatus => trace(&StageStatus::default()),
        MessageKind::Odometry => trace(&Odometry::default()),
        MessageKind::VehiclePose => trace(&VehiclePose::default()),
        MessageKind::TrackSet => {
            let mut m = TrackSet::default();
            let _ = m.tracks.push(Track::default());
            trace(&m)
        }
        MessageKind::CollisionWarning => trace(&CollisionWarning::default()),
    };
    // Exemplars are built above with an element in every sequence, so tracing cannot fail.
    traced.expect("every exemplar has an element in each sequence").render()
}

/// A field's type as the definition writes it.
#[derive(Debug, Clone, PartialEq)]
enum FieldType {
    Primitive(&'static str),
    Struct(&'static str),
    Array(Box<FieldType>, usize),
    Sequence(Box<FieldType>),
}

impl FieldType {
    fn write(&self, out: &mut String) {
        match self {
            Self::Primitive(p) => out.push_str(p),
            Self::Struct(name) => {
                out.push_str(PACKAGE);
                out.push('/');
                out.push_str(name);
            }
            Self::Array(t, n) => {
                t.write(out);
                out.push_str(&format!("[{n}]"));
            }
            Self::Sequence(t) => {
                t.write(out);
                out.push_str("[]");
            }
        }
    }
}

/// The structs met while tracing, the top-level one first.
#[derive(Debug, Default)]
struct Traced {
    structs: Vec<(&'static str, Vec<(&'static str, FieldType)>)>,
}

impl Traced {
    fn render(&self) -> String {
        let mut out = String::new();
        // The top-level struct is registered last (its fields finish after theirs).
        let mut order: Vec<_> = self.structs.iter().collect();
        order.rotate_right(1);
        for (i, (name, fields)) in order.iter().enumerate() {
            if i > 0 {
                out.push_str("================================================================================\n");
                out.push_str(&format!("MSG: {PACKAGE}/{name}\n"));
            }
            for (field, ty) in fields {
                ty.write(&mut out);
                out.push(' ');
                out.push_str(field);
                out.push('\n');
            }
        }
        out
    }
}

fn trace<T: Serialize>(value: &T) -> Result<Traced, TraceError> {
    let mut tracer = Tracer::default();
    value.serialize(&mut tracer)?;
    Ok(tracer.traced)
}

#[derive(Debug)]
struct TraceError(String);

impl std::fmt::Display for TraceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for TraceError {}
impl ser::Error for TraceError {
    fn custom<M: std::fmt::Display>(msg: M) -> Self {
        Self(msg.to_string())
    }
}

#[derive(Default)]
struct Tracer {
    traced: Traced,
}

fn unsupported(what: &str) -> Result<FieldType, TraceError> {
    Err(TraceError(format!("{what} has no ros2msg form")))
}

macro_rules! primitive {
    ($($method:ident: $t:ty => $name:literal),* $(,)?) => {
        $(fn $method(self, _: $t) -> Result<FieldType, TraceError> { Ok(FieldType::Primitive($name)) })*
    };
}

impl<'a> ser::Serializer for &'a mut Tracer {
    type Ok = FieldType;
    type Error = TraceError;
    type SerializeSeq = Elements<'a>;
    type SerializeTuple = Elements<'a>;
    type SerializeTupleStruct = ser::Impossible<FieldType, TraceError>;
    type SerializeTupleVariant = ser::Impossible<FieldType, TraceError>;
    type SerializeMap = ser::Impossible<FieldType, TraceError>;
    type SerializeStruct = Fields<'a>;
    type SerializeStructVariant = ser::Impossible<FieldType, TraceError>;

    primitive! {
        serialize_bool: bool => "bool", serialize_i8: i8 => "int8", serialize_i16: i16 => "int16",
        serialize_i32: i32 => "int32", serialize_i64: i64 => "int64", serialize_u8: u8 => "uint8",
        serialize_u16: u16 => "uint16", serialize_u32: u32 => "uint32", serialize_u64: u64 => "uint64",
        serialize_f32: f32 => "float32", serialize_f64: f64 => "float64",
    }
    fn serialize_char(self, _: char) -> Result<FieldType, TraceError> {
        unsupported("char")
    }
    fn serialize_str(self, _: &str) -> Result<FieldType, TraceError> {
        Ok(FieldType::Primitive("string"))
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<FieldType, TraceError> {
        Ok(FieldType::Sequence(Box::new(FieldType::Primitive("uint8"))))
    }
    fn serialize_none(self) -> Result<FieldType, TraceError> {
        unsupported("Option")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<FieldType, TraceError> {
        unsupported("Option")
    }
    fn serialize_unit(self) -> Result<FieldType, TraceError> {
        unsupported("()")
    }
    fn serialize_unit_struct(self, name: &'static str) -> Result<FieldType, TraceError> {
        unsupported(name)
    }
    fn serialize_unit_variant(self, name: &'static str, _: u32, _: &'static str) -> Result<FieldType, TraceError> {
        unsupported(name)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, value: &T) -> Result<FieldType, TraceError> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<FieldType, TraceError> {
        unsupported(name)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Elements<'a>, TraceError> {
        Ok(Elements { tracer: self, element: None, len: None })
    }
    fn serialize_tuple(self, len: usize) -> Result<Elements<'a>, TraceError> {
        Ok(Elements { tracer: self, element: None, len: Some(len) })
    }
    fn serialize_tuple_struct(self, name: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, TraceError> {
        Err(TraceError(format!("tuple struct {name} has no ros2msg form")))
    }
    fn serialize_tuple_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, TraceError> {
        Err(TraceError(format!("enum {name} has no ros2msg form")))
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, TraceError> {
        Err(TraceError("maps have no ros2msg form".into()))
    }
    fn serialize_struct(self, name: &'static str, _: usize) -> Result<Fields<'a>, TraceError> {
        Ok(Fields { tracer: self, name, fields: Vec::new() })
    }
    fn serialize_struct_variant(
        self,
        name: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, TraceError> {
        Err(TraceError(format!("enum {name} has no ros2msg form")))
    }
}

/// Elements of a sequence (`len: None`) or fixed array: the first one gives the element type.
struct Elements<'a> {
    tracer: &'a mut Tracer,
    element: Option<FieldType>,
    len: Option<usize>,
}

impl Elements<'_> {
    fn element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), TraceError> {
        let ty = value.serialize(&mut *self.tracer)?;
        match &self.element {
            None => self.element = Some(ty),
            Some(first) if *first != ty => return Err(TraceError("elements of one sequence differ in type".into())),
            Some(_) => {}
        }
        Ok(())
    }
    fn finish(self) -> Result<FieldType, TraceError> {
        let element = Box::new(self.element.ok_or_else(|| TraceError("an empty sequence shows no element type".into()))?);
        Ok(match self.len {
            Some(n) => FieldType::Array(element, n),
            None => FieldType::Sequence(element),
        })
    }
}

impl ser::SerializeSeq for Elements<'_> {
    type Ok = FieldType;
    type Error = TraceError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), TraceError> {
        self.element(value)
    }
    fn end(self) -> Result<FieldType, TraceError> {
        self.finish()
    }
}

impl ser::SerializeTuple for Elements<'_> {
    type Ok = FieldType;
    type Error = TraceError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, value: &T) -> Result<(), TraceError> {
        self.element(value)
    }
    fn end(self) -> Result<FieldType, TraceError> {
        self.finish()
    }
}

/// Fields of a struct; the struct is registered once, when its first instance ends.
struct Fields<'a> {
    tracer: &'a mut Tracer,
    name: &'static str,
    fields: Vec<(&'static str, FieldType)>,
}

impl ser::SerializeStruct for Fields<'_> {
    type Ok = FieldType;
    type Error = TraceError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, value: &T) -> Result<(), TraceError> {
        let ty = value.serialize(&mut *self.tracer)?;
        self.fields.push((key, ty));
        Ok(())
    }
    fn end(self) -> Result<FieldType, TraceError> {
        let structs = &mut self.tracer.traced.structs;
        match structs.iter().find(|(n, _)| *n == self.name) {
            Some((_, fields)) if *fields != self.fields => {
                return Err(TraceError(format!("two instances of {} trace differently", self.name)))
            }
            Some(_) => {}
            None => structs.push((self.name, self.fields)),
        }
        Ok(FieldType::Struct(self.name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laser_scan_definition_names_every_field_with_its_type() {
        let text = ros2msg(MessageKind::LaserScan);
        let first: Vec<&str> = text.lines().take_while(|l| !l.starts_with('=')).collect();
        assert_eq!(
            first,
            [
                "swarm/Header header",
                "float32 angle_min",
                "float32 angle_increment",
                "float32 time_increment",
                "float32 scan_time",
                "float32 range_min",
                "float32 range_max",
                "float32[] ranges",
                "float32[] intensities",
                "uint8[] flags",
            ]
        );
        assert!(
            text.contains("MSG: swarm/Header\nuint32 vehicle_id\nuint32 sensor_id\nuint64 sequence\nswarm/FleetStamp stamp\n")
        );
        assert!(text.contains("MSG: swarm/FleetStamp\nint64 ns\nint64 error_bound_ns\n"));
        assert!(text.contains("MSG: swarm/Pose2\nfloat64 x\nfloat64 y\nfloat64 theta\n"));
    }

    #[test]
    fn every_kind_has_a_definition_with_fixed_arrays_and_nested_types() {
        for kind in MessageKind::ALL {
            let text = ros2msg(kind);
            assert!(!text.is_empty(), "{kind:?}");
            // Each nested type once.
            let nested: Vec<&str> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
            let mut unique = nested.clone();
            unique.dedup();
            assert_eq!(nested, unique, "{kind:?}");
        }
        assert!(ros2msg(MessageKind::StageStatus).starts_with("uint8[32] name\n"));
        assert!(ros2msg(MessageKind::CandidateSet).contains("uint16[2] lines\n"));
        assert_eq!(schema_name(MessageKind::GateStatus), "swarm/msg/GateStatus");
    }
}
