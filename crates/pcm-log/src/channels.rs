//! Every channel pcm writes, in one place: topic, schema name, JSON Schema and the typed message
//! (SPEC §9). Messages are JSON (`message_encoding = "json"`), schemas are JSON Schema
//! (`schema encoding = "jsonschema"`, draft 2020-12), so Foxglove plots the fields directly and
//! Python validates them with `jsonschema`.
//!
//! Units follow SPEC §2: pressures in kPa (gauge), positions in mm, times in s. Every `f64` field
//! is written through [`crate::float`]: finite values as numbers, NaN/±∞ as the strings
//! `"NaN"`, `"Infinity"`, `"-Infinity"` (never as `null`).
//!
//! | topic            | message                | schema name        |
//! |------------------|------------------------|--------------------|
//! | `/pcm/command`   | [`CommandMsg`]         | `pcm.Command`      |
//! | `/pcm/pressure`  | [`PressureMsg`]        | `pcm.Pressure`     |
//! | `/pcm/position`  | [`PositionMsg`]        | `pcm.Position`     |
//! | `/pcm/target`    | [`TargetMsg`]          | `pcm.Target`       |
//! | `/pcm/safety`    | [`SafetyMsg`]          | `pcm.Safety`       |
//! | `/pcm/episode`   | [`EpisodeMsg`]         | `pcm.Episode`      |
//! | `/train/metrics` | [`MetricsMsg`]         | `pcm.TrainMetrics` |
//! | `/hw/raw`        | [`RawFrameMsg`]        | `pcm.RawFrame`     |
//! | `/scene`         | [`crate::foxglove::SceneUpdate`]    | `foxglove.SceneUpdate`    |
//! | `/tf`            | [`crate::foxglove::FrameTransform`] | `foxglove.FrameTransform` |
//!
//! The two Foxglove channels (the arm's 3D scene, SPEC §13) are defined in [`crate::foxglove`].

use crate::float;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;

/// Message encoding of every pcm channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every pcm schema.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The JSON Schema dialect of the schemas.
pub const JSON_SCHEMA_DIALECT: &str = "https://json-schema.org/draft/2020-12/schema";

/// Muscle names in SPEC order (u11, u12, u13, u21, u22, u23): the order of every 6-vector.
pub const MUSCLES: [&str; 6] = ["u11", "u12", "u13", "u21", "u22", "u23"];

/// The channels pcm writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ChannelId {
    /// `/pcm/command`: pressure set-points before and after the safety filter.
    Command,
    /// `/pcm/pressure`: measured muscle pressures.
    Pressure,
    /// `/pcm/position`: measured or simulated tip position.
    Position,
    /// `/pcm/target`: the current target position.
    Target,
    /// `/pcm/safety`: supervisor state changes and faults, with their reason.
    Safety,
    /// `/pcm/episode`: one summary per episode.
    Episode,
    /// `/train/metrics`: named training metrics per iteration/epoch.
    Metrics,
    /// `/hw/raw`: raw serial frames (hardware runs only).
    RawFrame,
    /// `/scene`: the arm's 3D scene (`foxglove.SceneUpdate`, [`crate::foxglove`]).
    Scene,
    /// `/tf`: the tip frame in the base frame (`foxglove.FrameTransform`).
    Tf,
}

impl ChannelId {
    /// Every channel, in a fixed order (the index is [`ChannelId::index`]).
    pub const ALL: [ChannelId; 10] = [
        ChannelId::Command,
        ChannelId::Pressure,
        ChannelId::Position,
        ChannelId::Target,
        ChannelId::Safety,
        ChannelId::Episode,
        ChannelId::Metrics,
        ChannelId::RawFrame,
        ChannelId::Scene,
        ChannelId::Tf,
    ];

    /// Position in [`ChannelId::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The MCAP topic.
    pub fn topic(self) -> &'static str {
        match self {
            ChannelId::Command => "/pcm/command",
            ChannelId::Pressure => "/pcm/pressure",
            ChannelId::Position => "/pcm/position",
            ChannelId::Target => "/pcm/target",
            ChannelId::Safety => "/pcm/safety",
            ChannelId::Episode => "/pcm/episode",
            ChannelId::Metrics => "/train/metrics",
            ChannelId::RawFrame => "/hw/raw",
            ChannelId::Scene => "/scene",
            ChannelId::Tf => "/tf",
        }
    }

    /// The MCAP schema name.
    pub fn schema_name(self) -> &'static str {
        match self {
            ChannelId::Command => "pcm.Command",
            ChannelId::Pressure => "pcm.Pressure",
            ChannelId::Position => "pcm.Position",
            ChannelId::Target => "pcm.Target",
            ChannelId::Safety => "pcm.Safety",
            ChannelId::Episode => "pcm.Episode",
            ChannelId::Metrics => "pcm.TrainMetrics",
            ChannelId::RawFrame => "pcm.RawFrame",
            ChannelId::Scene => "foxglove.SceneUpdate",
            ChannelId::Tf => "foxglove.FrameTransform",
        }
    }

    /// The channel with this topic, if it is one of pcm's.
    pub fn from_topic(topic: &str) -> Option<ChannelId> {
        ChannelId::ALL.into_iter().find(|c| c.topic() == topic)
    }

    /// The JSON Schema of the channel's messages.
    pub fn schema(self) -> Value {
        match self {
            ChannelId::Scene => return crate::foxglove::scene_update_schema(),
            ChannelId::Tf => return crate::foxglove::frame_transform_schema(),
            _ => {}
        }
        let num = float::number_schema;
        let vec6 = |what: &str| {
            json!({
                "type": "array",
                "description": format!("{what}, muscle order u11, u12, u13, u21, u22, u23"),
                "items": num(),
                "minItems": 6,
                "maxItems": 6
            })
        };
        let uint = || json!({ "type": "integer", "minimum": 0 });
        let string = || json!({ "type": "string" });
        let (description, props, required): (&str, Value, &[&str]) = match self {
            ChannelId::Command => (
                "Pressure set-points in kPa, as requested and as applied after the safety filter",
                json!({
                    "requested_kpa": vec6("requested set-point (kPa) before the safety filter"),
                    "applied_kpa": vec6("set-point (kPa) after the safety filter, as sent"),
                    "limited": { "type": "boolean",
                                 "description": "the filter changed at least one channel" }
                }),
                &["requested_kpa", "applied_kpa", "limited"],
            ),
            ChannelId::Pressure => (
                "Measured (or simulated) muscle pressures in kPa",
                json!({ "measured_kpa": vec6("pressure (kPa)") }),
                &["measured_kpa"],
            ),
            ChannelId::Position => (
                "Tip position in mm in the base frame",
                json!({
                    "x": num(), "y": num(), "z": num(),
                    "valid": { "type": "boolean" },
                    "source": { "type": "string", "enum": ["twin", "surrogate", "tracker", "hardware"] }
                }),
                &["x", "y", "z", "valid", "source"],
            ),
            ChannelId::Target => (
                "Target tip position in mm in the base frame",
                json!({
                    "x": num(), "y": num(), "z": num(),
                    "task": { "type": "integer", "minimum": 0 },
                    "name": string()
                }),
                &["x", "y", "z"],
            ),
            ChannelId::Safety => (
                "Safety supervisor state changes and faults",
                json!({
                    "kind": { "type": "string", "enum": ["state_change", "fault", "info"] },
                    "from": string(),
                    "to": string(),
                    "reason": string()
                }),
                &["kind", "to", "reason"],
            ),
            ChannelId::Episode => (
                "One episode's summary",
                json!({
                    "episode": uint(),
                    "task": uint(),
                    "steps": uint(),
                    "return": num(),
                    "final_distance_mm": num(),
                    "final_error_mm": {
                        "type": "array", "items": num(), "minItems": 3, "maxItems": 3,
                        "description": "x_H - x* per axis (mm)"
                    }
                }),
                &["episode", "steps", "return"],
            ),
            ChannelId::Metrics => (
                "Named training metrics of one iteration/epoch",
                json!({
                    "source": { "type": "string",
                                "description": "what produced them, e.g. train-dynamics" },
                    "iteration": uint(),
                    "metrics": { "type": "object", "additionalProperties": num() }
                }),
                &["source", "iteration", "metrics"],
            ),
            ChannelId::RawFrame => (
                "One raw serial frame",
                json!({
                    "direction": { "type": "string", "enum": ["tx", "rx"] },
                    "len": uint(),
                    "hex": { "type": "string", "pattern": "^([0-9a-f]{2})*$" }
                }),
                &["direction", "len", "hex"],
            ),
            ChannelId::Scene | ChannelId::Tf => unreachable!("returned above"),
        };
        json!({
            "$schema": JSON_SCHEMA_DIALECT,
            "title": self.schema_name(),
            "description": description,
            "type": "object",
            "properties": props,
            "required": required,
            "additionalProperties": false
        })
    }
}

/// A typed message of one pcm channel.
pub trait LogMessage: Serialize {
    /// The channel it is written to.
    const CHANNEL: ChannelId;
}

/// `/pcm/command`: the pressure set-points of one control period, before and after the safety
/// filter. Where no filter runs (the twin), both are the same ([`CommandMsg::unfiltered`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandMsg {
    /// Requested set-points (kPa) before the safety filter.
    #[serde(with = "float::array")]
    pub requested_kpa: [f64; 6],
    /// Set-points (kPa) after the safety filter, as sent.
    #[serde(with = "float::array")]
    pub applied_kpa: [f64; 6],
    /// Whether the filter changed at least one channel.
    pub limited: bool,
}

impl CommandMsg {
    /// A command that passed no filter: `applied = requested`, `limited = false`.
    pub fn unfiltered(kpa: [f64; 6]) -> Self {
        CommandMsg {
            requested_kpa: kpa,
            applied_kpa: kpa,
            limited: false,
        }
    }

    /// A filtered command; `limited` is set where any channel differs (bitwise, so a NaN request
    /// replaced by a safe value counts as limited).
    pub fn filtered(requested_kpa: [f64; 6], applied_kpa: [f64; 6]) -> Self {
        let limited = requested_kpa
            .iter()
            .zip(&applied_kpa)
            .any(|(r, a)| r.to_bits() != a.to_bits());
        CommandMsg {
            requested_kpa,
            applied_kpa,
            limited,
        }
    }
}

impl LogMessage for CommandMsg {
    const CHANNEL: ChannelId = ChannelId::Command;
}

/// `/pcm/pressure`: measured muscle pressures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PressureMsg {
    /// Pressures (kPa), muscle order u11…u23.
    #[serde(with = "float::array")]
    pub measured_kpa: [f64; 6],
}

impl LogMessage for PressureMsg {
    const CHANNEL: ChannelId = ChannelId::Pressure;
}

/// Where a position came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionSource {
    /// The physics twin.
    Twin,
    /// The LSTM surrogate.
    Surrogate,
    /// An external tracker (camera, motion capture).
    Tracker,
    /// Another hardware sensor.
    Hardware,
}

/// `/pcm/position`: tip position (mm, base frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionMsg {
    /// x (mm).
    #[serde(with = "float::scalar")]
    pub x: f64,
    /// y (mm).
    #[serde(with = "float::scalar")]
    pub y: f64,
    /// z (mm).
    #[serde(with = "float::scalar")]
    pub z: f64,
    /// Whether the source flagged the sample valid (a tracker can lose the marker).
    pub valid: bool,
    /// Where it came from.
    pub source: PositionSource,
}

impl PositionMsg {
    /// A valid position `[x, y, z]` (mm) from `source`.
    pub fn new(p: [f64; 3], source: PositionSource) -> Self {
        PositionMsg {
            x: p[0],
            y: p[1],
            z: p[2],
            valid: true,
            source,
        }
    }
}

impl LogMessage for PositionMsg {
    const CHANNEL: ChannelId = ChannelId::Position;
}

/// `/pcm/target`: the target position (mm, base frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetMsg {
    /// x* (mm).
    #[serde(with = "float::scalar")]
    pub x: f64,
    /// y* (mm).
    #[serde(with = "float::scalar")]
    pub y: f64,
    /// z* (mm).
    #[serde(with = "float::scalar")]
    pub z: f64,
    /// Task index, if the target belongs to a numbered task.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<u64>,
    /// Task name (e.g. `"task1"`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

impl TargetMsg {
    /// A target `[x, y, z]` (mm) without task index or name.
    pub fn new(p: [f64; 3]) -> Self {
        TargetMsg {
            x: p[0],
            y: p[1],
            z: p[2],
            task: None,
            name: None,
        }
    }
}

impl LogMessage for TargetMsg {
    const CHANNEL: ChannelId = ChannelId::Target;
}

/// What a [`SafetyMsg`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyKind {
    /// A lifecycle/supervisor state change (e.g. `vented` → `armed`).
    StateChange,
    /// A fault (latching or not); `reason` says which.
    Fault,
    /// Anything else worth recording (e.g. a verified vent read-back).
    Info,
}

/// `/pcm/safety`: a supervisor state change or fault, with its reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyMsg {
    /// What happened.
    pub kind: SafetyKind,
    /// The state before, where there was one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
    /// The state after.
    pub to: String,
    /// Human-readable reason (the fault, the user action, …).
    pub reason: String,
}

impl LogMessage for SafetyMsg {
    const CHANNEL: ChannelId = ChannelId::Safety;
}

/// `/pcm/episode`: one episode's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeMsg {
    /// Episode index (within the run).
    pub episode: u64,
    /// Task index, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<u64>,
    /// Number of steps taken.
    pub steps: u64,
    /// Undiscounted return Σ r_t.
    #[serde(rename = "return", with = "float::scalar")]
    pub ret: f64,
    /// ‖x_H − x*‖ (mm), if the episode had a target.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        with = "float::option"
    )]
    pub final_distance_mm: Option<f64>,
    /// x_H − x* per axis (mm), if the episode had a target.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "opt_vec3")]
    pub final_error_mm: Option<[f64; 3]>,
}

impl LogMessage for EpisodeMsg {
    const CHANNEL: ChannelId = ChannelId::Episode;
}

/// serde for `Option<[f64; 3]>` through [`float::array`].
mod opt_vec3 {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    struct V(#[serde(with = "crate::float::array")] [f64; 3]);

    pub fn serialize<S: Serializer>(x: &Option<[f64; 3]>, s: S) -> Result<S::Ok, S::Error> {
        match x {
            Some(v) => V(*v).serialize(s),
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<[f64; 3]>, D::Error> {
        V::deserialize(d).map(|v| Some(v.0))
    }
}

/// `/train/metrics`: named metrics of one iteration (meta-training) or epoch (LSTM training).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsMsg {
    /// What produced them, e.g. `"train-dynamics"`, `"meta-train"`, `"adapt"`.
    pub source: String,
    /// Iteration or epoch number.
    pub iteration: u64,
    /// The metrics by name (e.g. `train_rmse`, `kl`, `step_size`).
    #[serde(with = "float::map")]
    pub metrics: BTreeMap<String, f64>,
}

impl MetricsMsg {
    /// Build from `(name, value)` pairs (a later duplicate name wins).
    pub fn new(source: &str, iteration: u64, metrics: &[(&str, f64)]) -> Self {
        MetricsMsg {
            source: source.to_owned(),
            iteration,
            metrics: metrics.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect(),
        }
    }
}

impl LogMessage for MetricsMsg {
    const CHANNEL: ChannelId = ChannelId::Metrics;
}

/// Direction of a raw frame, seen from the PC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Sent by the PC.
    Tx,
    /// Received by the PC.
    Rx,
}

/// `/hw/raw`: one raw serial frame, bytes as lowercase hex.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFrameMsg {
    /// Sent or received.
    pub direction: Direction,
    /// Number of bytes.
    pub len: u64,
    /// The bytes, two lowercase hex digits each, no separators.
    pub hex: String,
}

impl RawFrameMsg {
    /// The frame `bytes` in `direction`.
    pub fn new(direction: Direction, bytes: &[u8]) -> Self {
        RawFrameMsg {
            direction,
            len: bytes.len() as u64,
            hex: to_hex(bytes),
        }
    }
}

impl LogMessage for RawFrameMsg {
    const CHANNEL: ChannelId = ChannelId::RawFrame;
}

/// Lowercase hex of `bytes` (two digits per byte, no separators).
pub fn to_hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(DIGITS[usize::from(b >> 4)] as char);
        s.push(DIGITS[usize::from(b & 0xf)] as char);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Minimal structural check of a serialised message against its schema: the keys are
    /// declared properties, required ones are present, float fields are numbers or the
    /// non-finite strings, arrays have their declared length. (The full JSON Schema validation
    /// runs in Python, `crates/pcm-py/tests/test_mcap_logs.py`.)
    fn check_against_schema(channel: ChannelId, msg: &Value) {
        let schema = channel.schema();
        let props = schema["properties"].as_object().unwrap();
        let obj = msg.as_object().unwrap();
        for key in obj.keys() {
            assert!(props.contains_key(key), "{channel:?}: {key} not in schema");
        }
        for req in schema["required"].as_array().unwrap() {
            assert!(
                obj.contains_key(req.as_str().unwrap()),
                "{channel:?}: {req} missing"
            );
        }
        for (k, v) in obj {
            let p = &props[k];
            if let Some(n) = p.get("minItems") {
                assert_eq!(v.as_array().unwrap().len() as u64, n.as_u64().unwrap());
            }
            if p.get("oneOf").is_some() {
                assert!(
                    v.is_number() || matches!(v.as_str(), Some("NaN" | "Infinity" | "-Infinity")),
                    "{channel:?}.{k} = {v}"
                );
            }
            if let Some(e) = p.get("enum") {
                assert!(e.as_array().unwrap().contains(v), "{channel:?}.{k} = {v}");
            }
        }
    }

    fn samples() -> Vec<(ChannelId, Value)> {
        let v = |m: &dyn erased::Ser| m.value();
        vec![
            (
                ChannelId::Command,
                v(&CommandMsg::filtered(
                    [f64::NAN, 1., 2., 3., 4., 5.],
                    [0.; 6],
                )),
            ),
            (
                ChannelId::Pressure,
                v(&PressureMsg {
                    measured_kpa: [1.0; 6],
                }),
            ),
            (
                ChannelId::Position,
                v(&PositionMsg::new([0., 0., 830.], PositionSource::Twin)),
            ),
            (
                ChannelId::Target,
                v(&TargetMsg {
                    task: Some(1),
                    name: Some("task1".into()),
                    ..TargetMsg::new([0., 80., 740.])
                }),
            ),
            (
                ChannelId::Safety,
                v(&SafetyMsg {
                    kind: SafetyKind::Fault,
                    from: Some("armed".into()),
                    to: "vented".into(),
                    reason: "non-finite command".into(),
                }),
            ),
            (
                ChannelId::Episode,
                v(&EpisodeMsg {
                    episode: 3,
                    task: None,
                    steps: 10,
                    ret: -0.5,
                    final_distance_mm: Some(f64::INFINITY),
                    final_error_mm: Some([1., 2., 3.]),
                }),
            ),
            (
                ChannelId::Metrics,
                v(&MetricsMsg::new("train-dynamics", 4, &[("loss", f64::NAN)])),
            ),
            (
                ChannelId::RawFrame,
                v(&RawFrameMsg::new(Direction::Tx, &[0x01, 0x10, 0xab])),
            ),
            (
                ChannelId::Scene,
                v(&crate::foxglove::SceneUpdate {
                    deletions: vec![],
                    entities: vec![crate::foxglove::SceneEntity::new(1, "target", &[])],
                }),
            ),
            (
                ChannelId::Tf,
                v(&crate::foxglove::FrameTransform {
                    timestamp: crate::foxglove::Time::from_ns(5),
                    parent_frame_id: "base".into(),
                    child_frame_id: "tip".into(),
                    translation: crate::foxglove::mm_to_m([0.0, 0.0, 830.0]),
                    rotation: crate::foxglove::Quaternion::IDENTITY,
                }),
            ),
        ]
    }

    mod erased {
        pub trait Ser {
            fn value(&self) -> serde_json::Value;
        }
        impl<T: serde::Serialize> Ser for T {
            fn value(&self) -> serde_json::Value {
                serde_json::to_value(self).unwrap()
            }
        }
    }

    #[test]
    fn every_channel_has_a_sample_that_fits_its_schema() {
        let s = samples();
        assert_eq!(s.len(), ChannelId::ALL.len());
        for (c, msg) in &s {
            check_against_schema(*c, msg);
        }
    }

    #[test]
    fn topics_are_unique_and_round_trip() {
        for (i, c) in ChannelId::ALL.iter().enumerate() {
            assert_eq!(c.index(), i);
            assert_eq!(ChannelId::from_topic(c.topic()), Some(*c));
            assert_eq!(c.schema()["title"], c.schema_name());
        }
        assert_eq!(ChannelId::from_topic("/nope"), None);
    }

    #[test]
    fn filtered_command_flags_changes() {
        assert!(!CommandMsg::filtered([1.0; 6], [1.0; 6]).limited);
        assert!(CommandMsg::filtered([1.0; 6], [0.5, 1., 1., 1., 1., 1.]).limited);
        let nan = CommandMsg::filtered([f64::NAN; 6], [0.0; 6]);
        assert!(nan.limited);
        let text = serde_json::to_string(&nan).unwrap();
        assert!(text.contains("\"NaN\"") && !text.contains("null"), "{text}");
    }

    #[test]
    fn hex_is_lowercase_pairs() {
        assert_eq!(to_hex(&[0x00, 0x0f, 0xa0, 0xff]), "000fa0ff");
        assert_eq!(RawFrameMsg::new(Direction::Rx, &[]).hex, "");
    }

    #[test]
    fn episode_return_field_is_named_return() {
        let e = EpisodeMsg {
            episode: 0,
            task: Some(2),
            steps: 10,
            ret: -1.25,
            final_distance_mm: None,
            final_error_mm: None,
        };
        let v = serde_json::to_value(&e).unwrap();
        assert_eq!(v["return"], json!(-1.25));
        assert!(v.get("final_distance_mm").is_none());
        let back: EpisodeMsg = serde_json::from_value(v).unwrap();
        assert_eq!(back, e);
    }
}
