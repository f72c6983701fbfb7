//! The Foxglove 3D scene of the arm (SPEC §13 "Foxglove scene"): `/scene`
//! (`foxglove.SceneUpdate`) and `/tf` (`foxglove.FrameTransform`), JSON messages with JSON
//! Schemas written here from Foxglove's documented message definitions (field names, types and
//! enums as <https://docs.foxglove.dev/docs/visualization/message-schemas> lists them; the JSON
//! form of a time or duration is `{sec, nsec}`, an enum is its integer value).
//!
//! Frame `base`: origin at the arm's base plate, +z along the unbent arm from base to tip (SPEC
//! §2). pcm works in mm; Foxglove in m, so every coordinate here is the mm value × 10⁻³,
//! rounded to the µm ([`mm_to_m`]). Entities of `/scene` (each one replaces the previous one
//! with the same id):
//!
//! | id         | primitive                         | what                                         |
//! |------------|-----------------------------------|----------------------------------------------|
//! | `section1` | line strip, ≥ 10 points           | backbone of section 1, base → its end        |
//! | `section2` | line strip, ≥ 10 points           | backbone of section 2, end of 1 → the tip    |
//! | `muscles`  | six line strips                   | u11, u12, u13, u21, u22, u23 at d = 37.5 mm  |
//! | `target`   | sphere (10 mm)                    | the target                                   |
//! | `trail`    | line strip                        | the tip's recent positions                   |
//!
//! Each entity's `metadata` says what is drawn (`shape`: e.g. "twin state (noise-free)" or
//! "twin static model for the applied pressures"; `trail`: which tip). `/tf` carries the
//! transform `base` → `tip` of the drawn shape (translation = its tip, rotation = R₁R₂ as a unit
//! quaternion, [`Quaternion::from_rotation`]).
//!
//! Non-finite numbers have no JSON form Foxglove accepts: [`ArmScene::update`] leaves out
//! non-finite points (and a non-finite target), [`ArmScene::transform`] returns `None` for a
//! non-finite tip, and serialising a non-finite `f64` field is an encode error, never a silent
//! `null`.

use crate::channels::JSON_SCHEMA_DIALECT;
use crate::channels::{ChannelId, LogMessage};
use crate::writer::{LogError, Logger};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{json, Value};
use std::collections::VecDeque;

/// The frame every entity is drawn in.
pub const BASE_FRAME: &str = "base";
/// The child frame of `/tf`: the tip of the drawn shape.
pub const TIP_FRAME: &str = "tip";
/// Diameter of the target sphere (m).
pub const TARGET_DIAMETER_M: f64 = 0.01;
/// Tip positions kept by a [`Trail`] by default (5 s at the 0.1 s control period).
pub const DEFAULT_TRAIL_LEN: usize = 50;

/// mm → m, rounded to the µm (far below the 0.5 mm camera noise; keeps the JSON short).
pub fn mm_to_m(p: [f64; 3]) -> Vector3 {
    let m = |v: f64| (v * 1e3).round() / 1e6;
    Vector3 {
        x: m(p[0]),
        y: m(p[1]),
        z: m(p[2]),
    }
}

/// serde for the `f64` fields: finite values as numbers, anything else an error (Foxglove's
/// JSON has no NaN; never a silent `null`).
mod finite {
    use super::*;
    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_f64(*x)
        } else {
            Err(serde::ser::Error::custom(format!(
                "non-finite value {x} in a Foxglove message (Foxglove's JSON has no NaN/inf)"
            )))
        }
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        f64::deserialize(d)
    }
}

/// `time`: a timestamp as seconds and nanoseconds (JSON `{sec, nsec}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Time {
    /// Whole seconds.
    pub sec: u32,
    /// Nanoseconds, 0 ≤ nsec < 10⁹.
    pub nsec: u32,
}

impl Time {
    /// From a log time in ns (seconds saturate at `u32::MAX`).
    pub fn from_ns(t_ns: u64) -> Self {
        Time {
            sec: u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: (t_ns % 1_000_000_000) as u32,
        }
    }

    /// Back to ns.
    pub fn to_ns(self) -> u64 {
        u64::from(self.sec) * 1_000_000_000 + u64::from(self.nsec)
    }
}

/// `duration`: a signed span as seconds and nanoseconds (JSON `{sec, nsec}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Duration {
    /// Whole seconds (may be negative).
    pub sec: i32,
    /// Nanoseconds, 0 ≤ nsec < 10⁹.
    pub nsec: u32,
}

/// `foxglove.Vector3` (also used for `foxglove.Point3`, which has the same fields).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vector3 {
    /// x (m).
    #[serde(with = "finite")]
    pub x: f64,
    /// y (m).
    #[serde(with = "finite")]
    pub y: f64,
    /// z (m).
    #[serde(with = "finite")]
    pub z: f64,
}

impl Vector3 {
    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

/// `foxglove.Point3`: a point (m).
pub type Point3 = Vector3;

/// `foxglove.Quaternion` (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quaternion {
    /// x.
    #[serde(with = "finite")]
    pub x: f64,
    /// y.
    #[serde(with = "finite")]
    pub y: f64,
    /// z.
    #[serde(with = "finite")]
    pub z: f64,
    /// w.
    #[serde(with = "finite")]
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion::IDENTITY
    }
}

impl Quaternion {
    /// The identity rotation.
    pub const IDENTITY: Quaternion = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    /// The unit quaternion of a rotation matrix `r` (row-major), by Shepperd's method: take the
    /// largest of 4w² = 1 + tr R, 4x² = 1 + R₀₀ − R₁₁ − R₂₂, … and the off-diagonal sums/
    /// differences for the rest (e.g. w = √(1 + tr R)/2, x = (R₂₁ − R₁₂)/(4w)); normalised,
    /// w ≥ 0.
    pub fn from_rotation(r: &[[f64; 3]; 3]) -> Self {
        let tr = r[0][0] + r[1][1] + r[2][2];
        let (x, y, z, w);
        if tr >= r[0][0].max(r[1][1]).max(r[2][2]) {
            let s = (1.0 + tr).max(0.0).sqrt() * 2.0; // 4w
            w = 0.25 * s;
            x = (r[2][1] - r[1][2]) / s;
            y = (r[0][2] - r[2][0]) / s;
            z = (r[1][0] - r[0][1]) / s;
        } else if r[0][0] >= r[1][1] && r[0][0] >= r[2][2] {
            let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).max(0.0).sqrt() * 2.0; // 4x
            w = (r[2][1] - r[1][2]) / s;
            x = 0.25 * s;
            y = (r[0][1] + r[1][0]) / s;
            z = (r[0][2] + r[2][0]) / s;
        } else if r[1][1] >= r[2][2] {
            let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).max(0.0).sqrt() * 2.0; // 4y
            w = (r[0][2] - r[2][0]) / s;
            x = (r[0][1] + r[1][0]) / s;
            y = 0.25 * s;
            z = (r[1][2] + r[2][1]) / s;
        } else {
            let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).max(0.0).sqrt() * 2.0; // 4z
            w = (r[1][0] - r[0][1]) / s;
            x = (r[0][2] + r[2][0]) / s;
            y = (r[1][2] + r[2][1]) / s;
            z = 0.25 * s;
        }
        let n = (x * x + y * y + z * z + w * w).sqrt();
        let sign = if w < 0.0 { -1.0 } else { 1.0 };
        if !(n.is_finite() && n > 0.0) {
            return Quaternion::IDENTITY;
        }
        Quaternion {
            x: sign * x / n,
            y: sign * y / n,
            z: sign * z / n,
            w: sign * w / n,
        }
    }

    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite() && self.w.is_finite()
    }
}

/// `foxglove.Pose`: position and orientation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Position (m).
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `foxglove.Color`: RGBA, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Color {
    /// Red.
    #[serde(with = "finite")]
    pub r: f64,
    /// Green.
    #[serde(with = "finite")]
    pub g: f64,
    /// Blue.
    #[serde(with = "finite")]
    pub b: f64,
    /// Alpha (1 = opaque).
    #[serde(with = "finite")]
    pub a: f64,
}

impl Color {
    /// An opaque colour.
    pub const fn rgb(r: f64, g: f64, b: f64) -> Self {
        Color { r, g, b, a: 1.0 }
    }
}

/// `foxglove.KeyValuePair`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyValuePair {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// `foxglove.LineType`: how the points of a [`LinePrimitive`] make lines (JSON: the integer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineType {
    /// 0: connected segments 0-1, 1-2, …, (n−1)-n.
    LineStrip = 0,
    /// 1: closed polygon 0-1, …, (n−1)-n, n-0.
    LineLoop = 1,
    /// 2: separate segments 0-1, 2-3, …
    LineList = 2,
}

impl Serialize for LineType {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u8(*self as u8)
    }
}

impl<'de> Deserialize<'de> for LineType {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match u8::deserialize(d)? {
            0 => Ok(LineType::LineStrip),
            1 => Ok(LineType::LineLoop),
            2 => Ok(LineType::LineList),
            v => Err(serde::de::Error::custom(format!(
                "line type {v}: expected 0 (LINE_STRIP), 1 (LINE_LOOP) or 2 (LINE_LIST)"
            ))),
        }
    }
}

/// `foxglove.LinePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinePrimitive {
    /// Drawing primitive.
    #[serde(rename = "type")]
    pub line_type: LineType,
    /// Origin of the points relative to the entity's frame.
    pub pose: Pose,
    /// Line thickness (m, or pixels when `scale_invariant`).
    #[serde(with = "finite")]
    pub thickness: f64,
    /// Whether `thickness` is in screen pixels.
    pub scale_invariant: bool,
    /// The points (m).
    pub points: Vec<Point3>,
    /// Colour of the whole line.
    pub color: Color,
    /// Per-point colours (pcm writes none).
    pub colors: Vec<Color>,
    /// Indices into `points` (pcm writes none: all points in order).
    pub indices: Vec<u32>,
}

impl LinePrimitive {
    /// A line strip through `points` (mm, non-finite ones left out) of `thickness_px` screen
    /// pixels.
    pub fn strip_mm(points: &[[f64; 3]], thickness_px: f64, color: Color) -> Self {
        LinePrimitive {
            line_type: LineType::LineStrip,
            pose: Pose::default(),
            thickness: thickness_px,
            scale_invariant: true,
            points: points
                .iter()
                .map(|p| mm_to_m(*p))
                .filter(Vector3::is_finite)
                .collect(),
            color,
            colors: Vec::new(),
            indices: Vec::new(),
        }
    }
}

/// `foxglove.SpherePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpherePrimitive {
    /// Centre and orientation.
    pub pose: Pose,
    /// Size (diameter) along each axis (m).
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// An empty list of a primitive pcm does not draw (arrows, cubes, …): always `[]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NoPrimitives;

impl Serialize for NoPrimitives {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        s.serialize_seq(Some(0))?.end()
    }
}

impl<'de> Deserialize<'de> for NoPrimitives {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Vec::<Value>::deserialize(d)?;
        if v.is_empty() {
            Ok(NoPrimitives)
        } else {
            Err(serde::de::Error::custom(
                "pcm scenes have no arrows, cubes, cylinders, triangles, texts or models",
            ))
        }
    }
}

/// `foxglove.SceneEntity`: one drawn object (replaces any earlier one with the same `id`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneEntity {
    /// Timestamp.
    pub timestamp: Time,
    /// Frame of reference ([`BASE_FRAME`]).
    pub frame_id: String,
    /// Identifier (`section1`, `section2`, `muscles`, `target`, `trail`).
    pub id: String,
    /// Lifetime (zero: until replaced).
    pub lifetime: Duration,
    /// Whether it follows `frame_id` when that frame moves.
    pub frame_locked: bool,
    /// What is drawn (keys unique).
    pub metadata: Vec<KeyValuePair>,
    /// Arrow primitives (none).
    pub arrows: NoPrimitives,
    /// Cube primitives (none).
    pub cubes: NoPrimitives,
    /// Sphere primitives.
    pub spheres: Vec<SpherePrimitive>,
    /// Cylinder primitives (none).
    pub cylinders: NoPrimitives,
    /// Line primitives.
    pub lines: Vec<LinePrimitive>,
    /// Triangle-list primitives (none).
    pub triangles: NoPrimitives,
    /// Text primitives (none).
    pub texts: NoPrimitives,
    /// Model primitives (none).
    pub models: NoPrimitives,
}

impl SceneEntity {
    /// An empty entity `id` in [`BASE_FRAME`] at `t_ns`, lifetime zero, with `metadata`.
    pub fn new(t_ns: u64, id: &str, metadata: &[(&str, &str)]) -> Self {
        SceneEntity {
            timestamp: Time::from_ns(t_ns),
            frame_id: BASE_FRAME.to_owned(),
            id: id.to_owned(),
            lifetime: Duration::default(),
            frame_locked: false,
            metadata: metadata
                .iter()
                .map(|(k, v)| KeyValuePair {
                    key: (*k).to_owned(),
                    value: (*v).to_owned(),
                })
                .collect(),
            arrows: NoPrimitives,
            cubes: NoPrimitives,
            spheres: Vec::new(),
            cylinders: NoPrimitives,
            lines: Vec::new(),
            triangles: NoPrimitives,
            texts: NoPrimitives,
            models: NoPrimitives,
        }
    }

    /// The value of metadata `key`, if present.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|kv| kv.key == key)
            .map(|kv| kv.value.as_str())
    }
}

/// `foxglove.SceneEntityDeletionType` (JSON: the integer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneEntityDeletionType {
    /// 0: delete the entity with the matching id.
    MatchingId = 0,
    /// 1: delete every entity.
    All = 1,
}

impl Serialize for SceneEntityDeletionType {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u8(*self as u8)
    }
}

impl<'de> Deserialize<'de> for SceneEntityDeletionType {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match u8::deserialize(d)? {
            0 => Ok(SceneEntityDeletionType::MatchingId),
            1 => Ok(SceneEntityDeletionType::All),
            v => Err(serde::de::Error::custom(format!(
                "deletion type {v}: expected 0 (MATCHING_ID) or 1 (ALL)"
            ))),
        }
    }
}

/// `foxglove.SceneEntityDeletion`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneEntityDeletion {
    /// Only entities before this time are deleted.
    pub timestamp: Time,
    /// Which entities.
    #[serde(rename = "type")]
    pub deletion_type: SceneEntityDeletionType,
    /// The id, for [`SceneEntityDeletionType::MatchingId`].
    pub id: String,
}

/// `/scene`: `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneUpdate {
    /// Deletions (applied first; pcm writes none, entities replace each other by id).
    pub deletions: Vec<SceneEntityDeletion>,
    /// Entities to add or replace.
    pub entities: Vec<SceneEntity>,
}

impl SceneUpdate {
    /// The entity `id`, if present.
    pub fn entity(&self, id: &str) -> Option<&SceneEntity> {
        self.entities.iter().find(|e| e.id == id)
    }
}

impl LogMessage for SceneUpdate {
    const CHANNEL: ChannelId = ChannelId::Scene;
}

/// `/tf`: `foxglove.FrameTransform`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameTransform {
    /// Timestamp.
    pub timestamp: Time,
    /// Parent frame ([`BASE_FRAME`]).
    pub parent_frame_id: String,
    /// Child frame ([`TIP_FRAME`]).
    pub child_frame_id: String,
    /// Translation of the child frame in the parent (m).
    pub translation: Vector3,
    /// Rotation of the child frame in the parent.
    pub rotation: Quaternion,
}

impl LogMessage for FrameTransform {
    const CHANNEL: ChannelId = ChannelId::Tf;
}

/// The tip's recent positions (mm), oldest first, at most `capacity` of them.
#[derive(Debug, Clone, PartialEq)]
pub struct Trail {
    points: VecDeque<[f64; 3]>,
    capacity: usize,
}

impl Default for Trail {
    fn default() -> Self {
        Trail::new(DEFAULT_TRAIL_LEN)
    }
}

impl Trail {
    /// An empty trail of at most `capacity` (≥ 1) points.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Trail {
            points: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Add a tip position (mm); non-finite ones are skipped, the oldest is dropped when full.
    pub fn push(&mut self, p: [f64; 3]) {
        if !p.iter().all(|v| v.is_finite()) {
            return;
        }
        if self.points.len() == self.capacity {
            self.points.pop_front();
        }
        self.points.push_back(p);
    }

    /// Forget every point (e.g. at an episode start).
    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// The points, oldest first.
    pub fn points(&self) -> Vec<[f64; 3]> {
        self.points.iter().copied().collect()
    }
}

/// Colours of the scene's entities.
pub mod colors {
    use super::Color;
    /// Section 1's backbone (blue).
    pub const SECTION1: Color = Color::rgb(0.12, 0.47, 0.71);
    /// Section 2's backbone (orange).
    pub const SECTION2: Color = Color::rgb(1.0, 0.5, 0.05);
    /// The muscles (grey, translucent).
    pub const MUSCLE: Color = Color {
        r: 0.5,
        g: 0.5,
        b: 0.5,
        a: 0.8,
    };
    /// The target (red).
    pub const TARGET: Color = Color::rgb(0.84, 0.15, 0.16);
    /// The trail (green).
    pub const TRAIL: Color = Color::rgb(0.17, 0.63, 0.17);
}

/// One frame of the arm's scene, in mm in the base frame: what [`Logger::arm_scene`] writes.
#[derive(Debug, Clone, Copy)]
pub struct ArmScene<'a> {
    /// Backbone points of section 1 and 2 (base → end of 1, end of 1 → tip).
    pub sections: [&'a [[f64; 3]]; 2],
    /// The six muscle lines, u11…u23.
    pub muscles: &'a [Vec<[f64; 3]>],
    /// Orientation of the tip of the drawn shape (row-major), for `/tf`.
    pub tip_rotation: [[f64; 3]; 3],
    /// The target, if any.
    pub target: Option<[f64; 3]>,
    /// The tip's recent positions, oldest first.
    pub trail: &'a [[f64; 3]],
    /// What the section and muscle lines show, e.g. "twin state (noise-free)" (metadata
    /// `shape`).
    pub shape: &'a str,
    /// Which tip the trail follows, e.g. "measured tip (/pcm/position)" (metadata `trail`).
    pub trail_source: &'a str,
}

impl ArmScene<'_> {
    /// The `/scene` message at `t_ns` (non-finite points left out).
    pub fn update(&self, t_ns: u64) -> SceneUpdate {
        let shape = [("shape", self.shape)];
        let mut entities = Vec::with_capacity(5);
        for (j, (id, color)) in [
            ("section1", colors::SECTION1),
            ("section2", colors::SECTION2),
        ]
        .into_iter()
        .enumerate()
        {
            let mut e = SceneEntity::new(t_ns, id, &shape);
            e.lines
                .push(LinePrimitive::strip_mm(self.sections[j], 6.0, color));
            entities.push(e);
        }
        let mut m = SceneEntity::new(
            t_ns,
            "muscles",
            &[
                ("shape", self.shape),
                ("order", "u11, u12, u13, u21, u22, u23"),
            ],
        );
        m.lines = self
            .muscles
            .iter()
            .map(|l| LinePrimitive::strip_mm(l, 2.0, colors::MUSCLE))
            .collect();
        entities.push(m);
        let mut target = SceneEntity::new(t_ns, "target", &[]);
        if let Some(p) = self.target.map(mm_to_m).filter(Vector3::is_finite) {
            target.spheres.push(SpherePrimitive {
                pose: Pose {
                    position: p,
                    orientation: Quaternion::IDENTITY,
                },
                size: Vector3 {
                    x: TARGET_DIAMETER_M,
                    y: TARGET_DIAMETER_M,
                    z: TARGET_DIAMETER_M,
                },
                color: colors::TARGET,
            });
        }
        entities.push(target);
        let mut trail = SceneEntity::new(t_ns, "trail", &[("trail", self.trail_source)]);
        trail
            .lines
            .push(LinePrimitive::strip_mm(self.trail, 3.0, colors::TRAIL));
        entities.push(trail);
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    /// The `/tf` message `base` → `tip` at `t_ns` (the tip of the drawn shape); `None` when the
    /// shape has no finite tip.
    pub fn transform(&self, t_ns: u64) -> Option<FrameTransform> {
        let tip = mm_to_m(*self.sections[1].last()?);
        let rotation = Quaternion::from_rotation(&self.tip_rotation);
        (tip.is_finite() && rotation.is_finite()).then(|| FrameTransform {
            timestamp: Time::from_ns(t_ns),
            parent_frame_id: BASE_FRAME.to_owned(),
            child_frame_id: TIP_FRAME.to_owned(),
            translation: tip,
            rotation,
        })
    }
}

impl Logger {
    /// `/scene`: a scene update.
    pub fn scene(&mut self, t_ns: u64, msg: &SceneUpdate) -> Result<(), LogError> {
        self.log(t_ns, msg)
    }

    /// `/tf`: a frame transform.
    pub fn tf(&mut self, t_ns: u64, msg: &FrameTransform) -> Result<(), LogError> {
        self.log(t_ns, msg)
    }

    /// The arm's scene at `t_ns`: one `/scene` update and (for a finite tip) one `/tf`.
    pub fn arm_scene(&mut self, t_ns: u64, scene: &ArmScene<'_>) -> Result<(), LogError> {
        self.scene(t_ns, &scene.update(t_ns))?;
        if let Some(tf) = scene.transform(t_ns) {
            self.tf(t_ns, &tf)?;
        }
        Ok(())
    }
}

// ----- JSON Schemas (from Foxglove's documented definitions) -----

fn object(title: &str, description: &str, props: Value) -> Value {
    let required: Vec<String> = props
        .as_object()
        .map(|o| o.keys().cloned().collect())
        .unwrap_or_default();
    json!({
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false
    })
}

fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

fn time_schema(description: &str) -> Value {
    json!({
        "title": "time",
        "description": description,
        "type": "object",
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "required": ["sec", "nsec"],
        "additionalProperties": false
    })
}

fn duration_schema(description: &str) -> Value {
    json!({
        "title": "duration",
        "description": description,
        "type": "object",
        "properties": {
            "sec": { "type": "integer" },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "required": ["sec", "nsec"],
        "additionalProperties": false
    })
}

fn vector3_schema(title: &str, description: &str) -> Value {
    object(
        title,
        description,
        json!({
            "x": number("x coordinate position (m)"),
            "y": number("y coordinate position (m)"),
            "z": number("z coordinate position (m)")
        }),
    )
}

fn quaternion_schema(description: &str) -> Value {
    object(
        "foxglove.Quaternion",
        description,
        json!({
            "x": number("x value"), "y": number("y value"),
            "z": number("z value"), "w": number("w value")
        }),
    )
}

fn pose_schema(description: &str) -> Value {
    object(
        "foxglove.Pose",
        description,
        json!({
            "position": vector3_schema("foxglove.Vector3", "Point denoting position in 3D space"),
            "orientation": quaternion_schema("Quaternion denoting orientation in 3D space")
        }),
    )
}

fn color_schema(description: &str) -> Value {
    let unit = |d: &str| json!({ "type": "number", "minimum": 0, "maximum": 1, "description": d });
    object(
        "foxglove.Color",
        description,
        json!({
            "r": unit("Red value between 0 and 1"),
            "g": unit("Green value between 0 and 1"),
            "b": unit("Blue value between 0 and 1"),
            "a": unit("Alpha value between 0 and 1")
        }),
    )
}

fn none_of(what: &str) -> Value {
    json!({
        "type": "array",
        "maxItems": 0,
        "description": format!("{what} primitives (foxglove.{what}Primitive[]); pcm draws none")
    })
}

fn line_schema() -> Value {
    object(
        "foxglove.LinePrimitive",
        "A primitive representing a series of points connected by lines",
        json!({
            "type": {
                "title": "foxglove.LineType",
                "description": "Drawing primitive to use for lines",
                "oneOf": [
                    { "title": "LINE_STRIP", "const": 0,
                      "description": "Connected line segments: 0-1, 1-2, ..., (n-1)-n" },
                    { "title": "LINE_LOOP", "const": 1,
                      "description": "Closed polygon: 0-1, 1-2, ..., (n-1)-n, n-0" },
                    { "title": "LINE_LIST", "const": 2,
                      "description": "Individual line segments: 0-1, 2-3, 4-5, ..." }
                ]
            },
            "pose": pose_schema("Origin of lines relative to reference frame"),
            "thickness": { "type": "number", "minimum": 0, "description": "Line thickness" },
            "scale_invariant": { "type": "boolean",
                "description": "Whether thickness is a fixed size in screen pixels (true) or in world coordinates (false)" },
            "points": { "type": "array", "description": "Points along the line",
                        "items": vector3_schema("foxglove.Point3", "A point in 3D space (m)") },
            "color": color_schema("Solid color to use for the whole line"),
            "colors": { "type": "array", "description": "Per-point colors (empty: use color)",
                        "items": color_schema("Color of one point") },
            "indices": { "type": "array", "description": "Indices into points and colors (empty: all in order)",
                         "items": { "type": "integer", "minimum": 0, "maximum": 4_294_967_295u64 } }
        }),
    )
}

fn sphere_schema() -> Value {
    object(
        "foxglove.SpherePrimitive",
        "A primitive representing a sphere or ellipsoid",
        json!({
            "pose": pose_schema("Position of the center of the sphere and orientation of the sphere"),
            "size": vector3_schema("foxglove.Vector3", "Size (diameter) of the sphere along each axis (m)"),
            "color": color_schema("Color of the sphere")
        }),
    )
}

fn entity_schema() -> Value {
    object(
        "foxglove.SceneEntity",
        "A visual element in a 3D scene; all its primitives share its frame of reference",
        json!({
            "timestamp": time_schema("Timestamp of the entity"),
            "frame_id": { "type": "string", "description": "Frame of reference" },
            "id": { "type": "string",
                    "description": "Identifier; replaces any prior entity on the same topic with the same id" },
            "lifetime": duration_schema("Time after timestamp after which the entity is removed; zero: until replaced"),
            "frame_locked": { "type": "boolean",
                              "description": "Whether the entity follows frame_id as it moves (true)" },
            "metadata": { "type": "array", "description": "User metadata (unique keys)",
                "items": object("foxglove.KeyValuePair", "A key with its associated value",
                    json!({ "key": { "type": "string", "description": "Key" },
                            "value": { "type": "string", "description": "Value" } })) },
            "arrows": none_of("Arrow"),
            "cubes": none_of("Cube"),
            "spheres": { "type": "array", "description": "Sphere primitives", "items": sphere_schema() },
            "cylinders": none_of("Cylinder"),
            "lines": { "type": "array", "description": "Line primitives", "items": line_schema() },
            "triangles": none_of("TriangleList"),
            "texts": none_of("Text"),
            "models": none_of("Model")
        }),
    )
}

/// JSON Schema of `/scene` (`foxglove.SceneUpdate`).
pub fn scene_update_schema() -> Value {
    let mut s = object(
        "foxglove.SceneUpdate",
        "An update to the entities displayed in a 3D scene (pcm: the arm, mm converted to m, frame base)",
        json!({
            "deletions": {
                "type": "array",
                "description": "Scene entities to delete",
                "items": object("foxglove.SceneEntityDeletion",
                    "Command to remove previously published entities",
                    json!({
                        "timestamp": time_schema("Only entities before this time are deleted"),
                        "type": {
                            "title": "foxglove.SceneEntityDeletionType",
                            "description": "Type of deletion action to perform",
                            "oneOf": [
                                { "title": "MATCHING_ID", "const": 0,
                                  "description": "Delete the existing entity on the same topic that has the provided id" },
                                { "title": "ALL", "const": 1,
                                  "description": "Delete all existing entities on the same topic" }
                            ]
                        },
                        "id": { "type": "string", "description": "Identifier of the entity to delete (MATCHING_ID)" }
                    }))
            },
            "entities": { "type": "array", "description": "Scene entities to add or replace",
                          "items": entity_schema() }
        }),
    );
    s["$schema"] = json!(JSON_SCHEMA_DIALECT);
    s
}

/// JSON Schema of `/tf` (`foxglove.FrameTransform`).
pub fn frame_transform_schema() -> Value {
    let mut s = object(
        "foxglove.FrameTransform",
        "A transform between two reference frames in 3D space (pcm: base -> tip, m)",
        json!({
            "timestamp": time_schema("Timestamp of transform"),
            "parent_frame_id": { "type": "string", "description": "Name of the parent frame" },
            "child_frame_id": { "type": "string", "description": "Name of the child frame" },
            "translation": vector3_schema("foxglove.Vector3", "Translation component of the transform (m)"),
            "rotation": quaternion_schema("Rotation component of the transform")
        }),
    );
    s["$schema"] = json!(JSON_SCHEMA_DIALECT);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    type Line = Vec<[f64; 3]>;

    fn sample() -> (Line, Line, Vec<Line>) {
        let s1: Vec<[f64; 3]> = (0..10).map(|k| [0.0, 0.0, 41.5 * k as f64]).collect();
        let s2: Vec<[f64; 3]> = (0..10)
            .map(|k| [k as f64, 0.0, 373.5 + 41.5 * k as f64])
            .collect();
        let muscles = vec![s1.clone(); 6];
        (s1, s2, muscles)
    }

    #[test]
    fn scene_has_the_five_entities_in_metres_and_round_trips() {
        let (s1, s2, muscles) = sample();
        let trail = [[1.0, 2.0, 800.0], [f64::NAN, 0.0, 0.0], [2.0, 3.0, 801.0]];
        let scene = ArmScene {
            sections: [&s1, &s2],
            muscles: &muscles,
            tip_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            target: Some([0.0, 80.0, 740.0]),
            trail: &trail,
            shape: "test",
            trail_source: "test tip",
        };
        let u = scene.update(1_500_000_000);
        let ids: Vec<&str> = u.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["section1", "section2", "muscles", "target", "trail"]);
        let s2e = u.entity("section2").unwrap();
        assert_eq!(
            s2e.timestamp,
            Time {
                sec: 1,
                nsec: 500_000_000
            }
        );
        assert_eq!(s2e.meta("shape"), Some("test"));
        let last = s2e.lines[0].points.last().unwrap();
        assert!((last.z - 0.747).abs() < 1e-12 && (last.x - 0.009).abs() < 1e-12);
        assert_eq!(u.entity("muscles").unwrap().lines.len(), 6);
        assert_eq!(u.entity("trail").unwrap().lines[0].points.len(), 2);
        let sphere = &u.entity("target").unwrap().spheres[0];
        assert!((sphere.pose.position.y - 0.08).abs() < 1e-12);
        let text = serde_json::to_string(&u).unwrap();
        assert!(!text.contains("null"), "{text}");
        let v: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["entities"][0]["lines"][0]["type"], json!(0));
        assert_eq!(v["entities"][0]["arrows"], json!([]));
        // serde_json parses floats to within an ulp or so (no `float_roundtrip`), so compare
        // the structure exactly and the numbers with a tolerance.
        let back: SceneUpdate = serde_json::from_str(&text).unwrap();
        assert_eq!(back.entities.len(), u.entities.len());
        for (b, e) in back.entities.iter().zip(&u.entities) {
            assert_eq!(
                (&b.id, &b.metadata, b.timestamp),
                (&e.id, &e.metadata, e.timestamp)
            );
            for (lb, le) in b.lines.iter().zip(&e.lines) {
                assert_eq!(lb.points.len(), le.points.len());
                for (pb, pe) in lb.points.iter().zip(&le.points) {
                    assert!(
                        (pb.x - pe.x).abs() + (pb.y - pe.y).abs() + (pb.z - pe.z).abs() < 1e-15
                    );
                }
            }
        }
        let tf = scene.transform(7).unwrap();
        assert_eq!(tf.parent_frame_id, "base");
        assert_eq!(tf.rotation, Quaternion::IDENTITY);
        assert!((tf.translation.z - 0.747).abs() < 1e-12);
    }

    #[test]
    fn non_finite_fields_are_an_error_not_null() {
        let v = Vector3 {
            x: f64::NAN,
            y: 0.0,
            z: 0.0,
        };
        assert!(serde_json::to_string(&v).is_err());
        let (s1, _, muscles) = sample();
        let bad = [[f64::NAN; 3]];
        let scene = ArmScene {
            sections: [&s1, &bad],
            muscles: &muscles,
            tip_rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            target: Some([f64::INFINITY, 0.0, 0.0]),
            trail: &[],
            shape: "test",
            trail_source: "test",
        };
        assert!(scene.transform(0).is_none());
        let u = scene.update(0);
        assert!(u.entity("target").unwrap().spheres.is_empty());
        assert!(serde_json::to_string(&u).is_ok());
    }

    #[test]
    fn quaternion_from_rotation_matches_axis_angle() {
        for (axis, angle) in [
            ([0.0, 0.0, 1.0], 0.3f64),
            ([1.0, 0.0, 0.0], 3.0),
            ([0.0, 1.0, 0.0], -2.9),
        ] {
            let (s, c) = angle.sin_cos();
            let [x, y, z]: [f64; 3] = axis;
            // Rodrigues: R = cI + s[a]× + (1 − c) a aᵀ.
            let r = [
                [
                    c + x * x * (1.0 - c),
                    x * y * (1.0 - c) - z * s,
                    x * z * (1.0 - c) + y * s,
                ],
                [
                    y * x * (1.0 - c) + z * s,
                    c + y * y * (1.0 - c),
                    y * z * (1.0 - c) - x * s,
                ],
                [
                    z * x * (1.0 - c) - y * s,
                    z * y * (1.0 - c) + x * s,
                    c + z * z * (1.0 - c),
                ],
            ];
            let q = Quaternion::from_rotation(&r);
            let sign = if angle < 0.0 { -1.0 } else { 1.0 };
            let (hs, hc) = (0.5 * angle.abs()).sin_cos();
            let want = [sign * x * hs, sign * y * hs, sign * z * hs, hc];
            let got = [q.x, q.y, q.z, q.w];
            for k in 0..4 {
                assert!((got[k] - want[k]).abs() < 1e-12, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn trail_keeps_the_most_recent_points() {
        let mut t = Trail::new(3);
        for k in 0..5 {
            t.push([k as f64, 0.0, 0.0]);
        }
        t.push([f64::NAN, 0.0, 0.0]);
        assert_eq!(
            t.points(),
            vec![[2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
        );
        t.clear();
        assert!(t.points().is_empty());
    }
}
