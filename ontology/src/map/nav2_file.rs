//! A Nav2 route graph file as serde types: the GeoJSON `FeatureCollection`,
//! its features, their properties and Nav2's `metadata` (with knowmesh's
//! own under `metadata.knowmesh`), and their geometries.
//!
//! As lenient as Nav2's loader: any JSON value reads as these types, so
//! that the rules ([`super::nav2`]) decide what a missing or mistyped field
//! means, and quote it. A value of another type than the rules want is
//! kept as written ([`Written`]); an object expected where something else
//! stands reads as absent ([`Obj`]).
//!
//! Not the `geojson` crate: it reads a `LineString`'s coordinates as one
//! list of positions, and `aws_graph.geojson` (edge 123) nests them as a
//! `MultiLineString`'s.

use serde::de::{DeserializeOwned, Deserializer, Error as _, IgnoredAny, SeqAccess, Visitor};
use serde::Deserialize;
use serde_json::Value;

use super::{NodeKind, ZoneSpec};

/// A value as the file wrote it, and as `T` when it reads as one.
#[derive(Debug, Clone)]
pub(super) struct Written<T> {
    pub raw: Value,
    pub typed: Option<T>,
}

impl<'de, T: DeserializeOwned> Deserialize<'de> for Written<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let raw = Value::deserialize(d)?;
        let typed = T::deserialize(&raw).ok();
        Ok(Written { raw, typed })
    }
}

/// A JSON object read as `T` (whose fields all read from anything), or
/// `None` for any other value: an array is not read by position, as serde
/// would read a struct.
#[derive(Debug, Clone)]
pub(super) struct Obj<T>(pub Option<T>);

impl<'de, T: DeserializeOwned> Deserialize<'de> for Obj<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match Value::deserialize(d)? {
            v @ Value::Object(_) => T::deserialize(v)
                .map(|t| Obj(Some(t)))
                .map_err(D::Error::custom),
            _ => Ok(Obj(None)),
        }
    }
}

impl<T> Obj<T> {
    pub fn get(&self) -> Option<&T> {
        self.0.as_ref()
    }
}

/// For a field whose `null` means something else than its absence:
/// `Some` whenever the key is there (with `#[serde(default)]` for `None`).
fn present<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    T::deserialize(d).map(Some)
}

/// A field read as `T`, or why not (serde's words), whenever the key is
/// there, `null` included.
fn checked<'de, D, T>(d: D) -> Result<Option<Result<T, String>>, D::Error>
where
    D: Deserializer<'de>,
    T: DeserializeOwned,
{
    let v = Value::deserialize(d)?;
    Ok(Some(T::deserialize(v).map_err(|e| e.to_string())))
}

/// The top level of a graph file.
#[derive(Debug, Deserialize)]
pub(super) struct FeatureCollection {
    /// `"FeatureCollection"`.
    #[serde(rename = "type", default)]
    pub kind: Option<Written<String>>,
    /// `None` when absent or not an array.
    #[serde(default)]
    pub features: Option<Written<Vec<Obj<Feature>>>>,
    /// What knowmesh adds at the top level.
    #[serde(default)]
    pub knowmesh: Option<Obj<CollectionExtra>>,
}

impl FeatureCollection {
    /// `"type": "FeatureCollection"`.
    pub fn is_feature_collection(&self) -> bool {
        self.kind
            .as_ref()
            .and_then(|k| k.typed.as_deref())
            .is_some_and(|t| t == "FeatureCollection")
    }

    /// The features, when `features` is an array.
    pub fn features(&self) -> Option<&[Obj<Feature>]> {
        self.features.as_ref()?.typed.as_deref()
    }

    /// `knowmesh.zones`, read or refused (serde's reason), when it is there.
    pub fn zones(&self) -> Option<&Result<Vec<ZoneSpec>, String>> {
        self.knowmesh.as_ref()?.get()?.zones.as_ref()
    }
}

/// The top level's `knowmesh`: the map's declared zones.
#[derive(Debug, Deserialize)]
pub(super) struct CollectionExtra {
    #[serde(default, deserialize_with = "checked")]
    pub zones: Option<Result<Vec<ZoneSpec>, String>>,
}

/// One feature: a node (`Point`) or an edge (`LineString`,
/// `MultiLineString`); Nav2 skips any other.
#[derive(Debug, Deserialize)]
pub(super) struct Feature {
    /// `None` when absent, `null` or not an object.
    #[serde(default)]
    pub properties: Option<Obj<Properties>>,
    /// `None` when absent or `null`; `Some(Obj(None))` when not an object.
    #[serde(default)]
    pub geometry: Option<Obj<Geometry>>,
}

impl Feature {
    pub fn properties(&self) -> Option<&Properties> {
        self.properties.as_ref()?.get()
    }
}

/// A feature's `properties`.
#[derive(Debug, Deserialize)]
pub(super) struct Properties {
    /// A node's Nav2 id, or an edge's (what error messages name a feature by).
    #[serde(default, deserialize_with = "present")]
    pub id: Option<Written<u64>>,
    /// An edge's start and end node ids. Either there (`null` too) makes a
    /// feature without geometry an edge.
    #[serde(default, deserialize_with = "present")]
    pub startid: Option<Written<u64>>,
    #[serde(default, deserialize_with = "present")]
    pub endid: Option<Written<u64>>,
    #[serde(default)]
    pub metadata: Option<Obj<Metadata>>,
}

impl Properties {
    pub fn metadata(&self) -> Option<&Metadata> {
        self.metadata.as_ref()?.get()
    }

    /// `metadata.knowmesh`, when it is an object.
    pub fn knowmesh(&self) -> Option<&Extra> {
        self.metadata()?.knowmesh.as_ref()?.get()
    }
}

/// Nav2's free-form `metadata`: what knowmesh reads of it.
#[derive(Debug, Deserialize)]
pub(super) struct Metadata {
    /// An edge's speed limit, a percentage of the robot's maximum speed.
    #[serde(default, deserialize_with = "present")]
    pub speed_limit: Option<Written<f64>>,
    #[serde(default)]
    pub knowmesh: Option<Obj<Extra>>,
}

/// `metadata.knowmesh`: what [`super::nav2::to_geojson`] adds for a
/// lossless round trip. `zone` and `region` read `null` as absent.
#[derive(Debug, Deserialize)]
pub(super) struct Extra {
    /// A node's own id (when it is not `n<int>`).
    #[serde(default, deserialize_with = "present")]
    pub id: Option<Written<String>>,
    #[serde(default, deserialize_with = "present")]
    pub kind: Option<Written<NodeKind>>,
    #[serde(default)]
    pub zone: Option<Written<String>>,
    #[serde(default)]
    pub region: Option<Written<String>>,
    /// An edge's length, when it is not the straight distance.
    #[serde(default, deserialize_with = "present")]
    pub length: Option<Written<f64>>,
    /// An edge's exact speed limit, m/s.
    #[serde(default, deserialize_with = "present")]
    pub speed_limit: Option<Written<f64>>,
}

/// A feature's `geometry`.
#[derive(Debug, Deserialize)]
pub(super) struct Geometry {
    /// `None` when absent or not a string.
    #[serde(rename = "type", default)]
    pub kind: Option<Written<String>>,
    /// Read by the geometry's type: a [`Position`], or a [`polyline`].
    #[serde(default)]
    pub coordinates: Option<Value>,
}

impl Geometry {
    pub fn kind(&self) -> Option<&str> {
        self.kind.as_ref()?.typed.as_deref()
    }
}

/// `[x, y, ...]` in metres: a position's first two numbers (what follows,
/// a height or anything, is not read).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Position {
    pub x: f64,
    pub y: f64,
}

impl<'de> Deserialize<'de> for Position {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Xy;
        impl<'de> Visitor<'de> for Xy {
            type Value = Position;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an [x, y] pair of numbers")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Position, A::Error> {
                let x = seq
                    .next_element::<f64>()?
                    .ok_or_else(|| A::Error::invalid_length(0, &self))?;
                let y = seq
                    .next_element::<f64>()?
                    .ok_or_else(|| A::Error::invalid_length(1, &self))?;
                while seq.next_element::<IgnoredAny>()?.is_some() {}
                Ok(Position { x, y })
            }
        }
        d.deserialize_seq(Xy)
    }
}

impl Position {
    /// A `Point`'s coordinates, when they are a position.
    pub fn of(coordinates: Option<&Value>) -> Option<Position> {
        Position::deserialize(coordinates?).ok()
    }
}

/// The parts of a `LineString`'s or `MultiLineString`'s coordinates, each a
/// list of positions; `None` when there are none. Either nesting is read
/// for either type: real files mix them (`aws_graph.geojson` has a
/// `LineString` with `MultiLineString` coordinates), the first coordinate
/// telling which it is.
pub(super) fn polyline(
    coordinates: Option<&Value>,
) -> Result<Option<Vec<Vec<Position>>>, &'static str> {
    let Some(v) = coordinates.filter(|v| !v.is_null()) else {
        return Ok(None);
    };
    let items = Vec::<Value>::deserialize(v).map_err(|_| "coordinates are not an array")?;
    let Some(first) = items.first() else {
        return Ok(None);
    };
    let is_position = |p: &Value| {
        Vec::<Value>::deserialize(p).is_ok_and(|c| c.first().is_some_and(Value::is_number))
    };
    let parts: Vec<Vec<Value>> = if is_position(first) {
        vec![items]
    } else {
        items
            .into_iter()
            .map(|part| {
                Vec::<Value>::deserialize(part)
                    .map_err(|_| "coordinates are neither points nor lists of points")
            })
            .collect::<Result<_, _>>()?
    };
    parts
        .into_iter()
        .map(|part| {
            part.iter()
                .map(|p| {
                    Position::deserialize(p)
                        .map_err(|_| "a coordinate is not an [x, y] pair of numbers")
                })
                .collect::<Result<Vec<_>, _>>()
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read<T: DeserializeOwned>(json: &str) -> T {
        serde_json::from_str(json).unwrap()
    }

    #[test]
    fn anything_reads_and_keeps_what_was_written() {
        let p: Properties = read(r#"{"id": -3, "startid": null, "metadata": {"knowmesh": 5}}"#);
        let id = p.id.as_ref().unwrap();
        assert_eq!(
            (id.raw.to_string(), id.typed),
            ("-3".to_string(), None::<u64>)
        );
        assert!(
            p.startid.as_ref().is_some_and(|s| s.raw.is_null()),
            "null is there"
        );
        assert!(p.endid.is_none());
        assert!(p.metadata().is_some() && p.knowmesh().is_none());
        let f: Feature = read(r#"{"properties": [1, 2], "geometry": 5}"#);
        assert!(f.properties().is_none(), "an array is no object");
        assert!(f.geometry.is_some_and(|g| g.get().is_none()));
        let c: FeatureCollection = read(r#"{"type": 7, "features": {}}"#);
        assert!(!c.is_feature_collection() && c.features().is_none());
        let e: Extra = read(r#"{"zone": null, "kind": "dock", "length": -2.0}"#);
        assert!(e.zone.is_none());
        assert!(e.kind.is_some_and(|k| k.typed.is_none() && k.raw == "dock"));
        assert_eq!(e.length.unwrap().raw.to_string(), "-2.0");
    }

    #[test]
    fn positions_and_polylines_read_both_nestings() {
        let v: Value = read("[1, 2, \"z\"]");
        assert_eq!(Position::of(Some(&v)), Some(Position { x: 1.0, y: 2.0 }));
        assert_eq!(Position::of(Some(&read("[1]"))), None);
        let flat: Value = read("[[0, 0], [3, 4]]");
        let nested: Value = read("[[[0, 0], [3, 4]], []]");
        assert_eq!(polyline(Some(&flat)).unwrap().unwrap().len(), 1);
        assert_eq!(polyline(Some(&nested)).unwrap().unwrap().len(), 2);
        assert_eq!(polyline(Some(&read("[]"))), Ok(None));
        assert_eq!(polyline(Some(&Value::Null)), Ok(None));
        assert_eq!(
            polyline(Some(&read("{}"))),
            Err("coordinates are not an array")
        );
        assert_eq!(
            polyline(Some(&read("[[[0, 0]], 5]"))),
            Err("coordinates are neither points nor lists of points")
        );
        assert_eq!(
            polyline(Some(&read("[[0, \"x\"], [1, 1]]"))),
            Err("a coordinate is not an [x, y] pair of numbers")
        );
    }
}
