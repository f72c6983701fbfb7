"""The arm's Foxglove scene (SPEC §13): every `/scene` (`foxglove.SceneUpdate`) and `/tf`
(`foxglove.FrameTransform`) message of a `pcm adapt` log on the twin is checked

(a) against Foxglove's own protobuf descriptors (package `foxglove-schemas-protobuf`): every JSON
    field name exists in the message descriptor with a compatible type, recursively; enums as
    their integer value or name (both are accepted by Foxglove's JSON); `time`/`duration` as
    `{sec, nsec}` (Foxglove's JSON form of google.protobuf.Timestamp/Duration);
(b) against the JSON Schema the log carries for its channel (jsonschema, the dialect it declares);

and for content (coordinates are rounded to the µm): ≥ 10 points per section strip, section 1
starting at the base, section 2 starting where section 1 ends, coordinates in metres, and the tip
(the end of section 2, the twin's noise-free tip) equal to `/pcm/position` (the measured tip,
camera noise σ = 0.5 mm) within 5σ.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import pytest

mcap_reader = pytest.importorskip("mcap.reader")
jsonschema = pytest.importorskip("jsonschema")
pytest.importorskip("foxglove_schemas_protobuf")
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform  # noqa: E402
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate  # noqa: E402
from google.protobuf.descriptor import FieldDescriptor as FD  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
NOISE_MM = 0.5

INTEGER_TYPES = {
    FD.TYPE_INT32, FD.TYPE_INT64, FD.TYPE_UINT32, FD.TYPE_UINT64, FD.TYPE_FIXED32,
    FD.TYPE_FIXED64, FD.TYPE_SFIXED32, FD.TYPE_SFIXED64, FD.TYPE_SINT32, FD.TYPE_SINT64,
}
FLOAT_TYPES = {FD.TYPE_DOUBLE, FD.TYPE_FLOAT}
TIME_TYPES = {"google.protobuf.Timestamp", "google.protobuf.Duration"}


def pcm_bin() -> Path:
    env = os.environ.get("PCM_BIN")
    if env:
        return Path(env)
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "pcm"
        if p.exists():
            return p
    pytest.skip("no pcm binary (set PCM_BIN)")


def is_repeated(field) -> bool:
    """`FieldDescriptor.is_repeated` (protobuf ≥ 6) or the older `label`."""
    flag = getattr(field, "is_repeated", None)
    if flag is not None:
        return bool(flag)
    return field.label == FD.LABEL_REPEATED


def check_against_descriptor(value, desc, path: str) -> None:
    """Every key of the JSON object `value` is a field of the protobuf message `desc` with a
    compatible type (recursively)."""
    assert isinstance(value, dict), f"{path}: expected an object, got {value!r}"
    if desc.full_name in TIME_TYPES:
        assert set(value) == {"sec", "nsec"}, f"{path}: time/duration must be {{sec, nsec}}"
        assert all(isinstance(v, int) and not isinstance(v, bool) for v in value.values())
        assert 0 <= value["nsec"] < 1_000_000_000, path
        if desc.full_name == "google.protobuf.Timestamp":
            assert value["sec"] >= 0, path
        return
    for key, v in value.items():
        field = desc.fields_by_name.get(key)
        assert field is not None, f"{path}.{key}: no such field in {desc.full_name}"
        repeated = is_repeated(field)
        items = v if repeated else [v]
        if repeated:
            assert isinstance(v, list), f"{path}.{key}: repeated field must be a list"
        for i, item in enumerate(items):
            where = f"{path}.{key}[{i}]" if repeated else f"{path}.{key}"
            check_scalar(item, field, where)


def check_scalar(item, field, where: str) -> None:
    t = field.type
    if t == FD.TYPE_MESSAGE:
        check_against_descriptor(item, field.message_type, where)
    elif t in FLOAT_TYPES:
        assert isinstance(item, (int, float)) and not isinstance(item, bool), where
        assert math.isfinite(item), where
    elif t in INTEGER_TYPES:
        assert isinstance(item, int) and not isinstance(item, bool), where
    elif t == FD.TYPE_BOOL:
        assert isinstance(item, bool), where
    elif t == FD.TYPE_STRING:
        assert isinstance(item, str), where
    elif t == FD.TYPE_ENUM:
        enum = field.enum_type
        if isinstance(item, str):
            assert item in enum.values_by_name, f"{where}: {item!r} not in {enum.full_name}"
        else:
            assert isinstance(item, int) and item in enum.values_by_number, (
                f"{where}: {item!r} not in {enum.full_name}"
            )
    else:
        raise AssertionError(f"{where}: unexpected protobuf type {t}")


@pytest.fixture(scope="module")
def adapt_log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("scene")
    log = d / "adapt.mcap"
    subprocess.run(
        [str(pcm_bin()), "adapt", "--init", "random", "--target", "0,80,740", "--updates", "2",
         "--log", str(log)],
        check=True, capture_output=True, timeout=300,
    )
    return log


def read(path: Path):
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        return [(s, c, m) for s, c, m in reader.iter_messages(log_time_order=True)]


def test_scene_and_tf_match_foxglove_descriptors_and_own_schemas(adapt_log: Path) -> None:
    msgs = read(adapt_log)
    descriptors = {"/scene": SceneUpdate.DESCRIPTOR, "/tf": FrameTransform.DESCRIPTOR}
    names = {"/scene": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform"}
    counts = {"/scene": 0, "/tf": 0}
    validators = {}
    for schema, channel, message in msgs:
        if channel.topic not in descriptors:
            continue
        counts[channel.topic] += 1
        assert schema.name == names[channel.topic]
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        if schema.id not in validators:
            doc = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            validators[schema.id] = cls(doc)
        value = json.loads(message.data)
        validators[schema.id].validate(value)
        check_against_descriptor(value, descriptors[channel.topic], channel.topic)
    assert counts["/scene"] >= 2 and counts["/tf"] == counts["/scene"], counts


def test_scene_content_sections_tip_and_units(adapt_log: Path) -> None:
    msgs = read(adapt_log)
    positions = {}
    scenes = []
    tfs = {}
    for _, channel, message in msgs:
        v = json.loads(message.data)
        if channel.topic == "/pcm/position":
            positions[message.log_time] = v
        elif channel.topic == "/scene":
            scenes.append((message.log_time, v))
        elif channel.topic == "/tf":
            tfs[message.log_time] = v
    assert scenes
    compared = 0
    for t, u in scenes:
        ents = {e["id"]: e for e in u["entities"]}
        assert {"section1", "section2", "muscles", "target", "trail"} <= set(ents)
        for e in ents.values():
            assert e["frame_id"] == "base"
        s1 = ents["section1"]["lines"][0]["points"]
        s2 = ents["section2"]["lines"][0]["points"]
        assert len(s1) >= 10 and len(s2) >= 10
        assert ents["section1"]["lines"][0]["type"] == 0  # LINE_STRIP
        assert all(abs(s1[0][k]) < 1e-12 for k in "xyz"), "section 1 starts at the base"
        assert all(abs(s1[-1][k] - s2[0][k]) < 1e-12 for k in "xyz"), "sections chain"
        muscles = ents["muscles"]["lines"]
        assert len(muscles) == 6
        # Metres: the arm is 0.83 m long; every point within 1 m of the base, the tip above 0.5 m.
        for p in s1 + s2 + [q for m in muscles for q in m["points"]]:
            assert math.sqrt(p["x"] ** 2 + p["y"] ** 2 + p["z"] ** 2) < 1.0
        assert s2[-1]["z"] > 0.5
        # Section 1's muscles (u11, u12, u13) start at d = 37.5 mm from the base.
        for m in muscles[:3]:
            p = m["points"][0]
            assert abs(math.hypot(p["x"], p["y"]) - 0.0375) < 2e-6  # µm rounding
        sphere = ents["target"]["spheres"][0]["pose"]["position"]
        assert (sphere["x"], sphere["y"], sphere["z"]) == pytest.approx((0.0, 0.08, 0.74))
        tf = tfs[t]
        assert tf["parent_frame_id"] == "base"
        assert tf["translation"] == pytest.approx(s2[-1], abs=1e-12)
        q = tf["rotation"]
        assert math.isclose(sum(q[k] ** 2 for k in "xyzw"), 1.0, rel_tol=1e-9)
        if t in positions:
            # The drawn tip is the twin's noise-free tip; /pcm/position is measured with
            # σ = 0.5 mm camera noise per axis: within 5σ on every axis.
            pos = positions[t]
            for k in "xyz":
                assert abs(s2[-1][k] * 1e3 - pos[k]) < 5 * NOISE_MM, (t, k, s2[-1], pos)
            compared += 1
            trail = ents["trail"]["lines"][0]["points"]
            assert trail[-1] == pytest.approx({k: pos[k] * 1e-3 for k in "xyz"}, abs=1e-6)
    assert compared >= 10, compared


def test_the_shipped_layout_shows_what_the_logs_carry(adapt_log: Path) -> None:
    """foxglove/pcm-layout.json: the 3D panel follows `base` and shows `/scene`; every plotted
    path and the raw-messages panel name a topic the logs have, and each plotted field is in that
    channel's schema."""
    layout = json.loads((REPO / "foxglove" / "pcm-layout.json").read_text())
    panels = layout["configById"]
    three_d = [c for k, c in panels.items() if k.startswith("3D!")]
    assert len(three_d) == 1
    assert three_d[0]["followTf"] == "base" and three_d[0]["topics"]["/scene"]["visible"]
    schemas = {}
    with open(adapt_log, "rb") as f:
        summary = mcap_reader.make_reader(f).get_summary()
        for ch in summary.channels.values():
            schemas[ch.topic] = json.loads(summary.schemas[ch.schema_id].data)
    plotted = [p["value"] for k, c in panels.items() if k.startswith("Plot!") for p in c["paths"]]
    assert plotted
    for path in plotted:
        topic, *fields = path.split(".")
        # /pcm/episode is written by the hardware and demo runs; adapt logs carry the others.
        if topic not in schemas:
            assert topic == "/pcm/episode", path
            continue
        node = schemas[topic]
        for field in fields:
            props = node.get("properties")
            if props is None:  # a free-form map (metrics)
                assert "additionalProperties" in node, path
                break
            assert field in props, f"{path}: no field {field!r} in {topic}'s schema"
            node = props[field]
    raw = [c["topicPath"] for k, c in panels.items() if k.startswith("RawMessages!")]
    assert raw == ["/pcm/safety"]
    # Every mosaic leaf is a configured panel.
    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(panels)
