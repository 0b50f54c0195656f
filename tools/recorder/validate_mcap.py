#!/usr/bin/env python3
"""Checks a robotcell recording with the PyPI `mcap` reader, independently of the Rust crate.

Usage: python3 tools/recorder/validate_mcap.py FILE.mcap [FILE.mcap ...]
Needs: pip install mcap   (pulls zstandard and lz4 for compressed chunks)

Checks, per file: every CRC (chunks, data section, summary) via make_reader(validate_crcs=True)
and a full iteration; every raw channel (message encoding robotcell.raw) has a layout schema
whose size equals each message's length and whose fields tile the payload; every Foxglove
channel has a well-known schema name and JSON messages; a channel of ours in JSON
(robotcell.Controller) has its JSON Schema, and every message holds the keys it requires; the
robotcell.tap.counts metadata
agrees with the raw message counts (camera/image counted on the JPEG channel that stands for
it when the raw frames are not recorded). Exits 1 naming the file and the fault, else prints a summary.
"""
import json
import sys
from collections import Counter

from mcap.reader import make_reader

FOXGLOVE = {"foxglove.CompressedImage", "foxglove.RawImage", "foxglove.FrameTransforms",
            "foxglove.JointStates", "foxglove.Log", "foxglove.SceneUpdate"}
# JSON channels of ours, for Foxglove panels that plot fields (deploy/foxglove/).
OURS = {"robotcell.Controller"}


def check_layout(topic, layout):
    end = 0
    for f in layout["fields"]:
        if f["offset"] != end:
            raise ValueError(f"{topic}: field {f['name']} at {f['offset']}, expected {end}")
        size = {"u8": 1, "u32": 4, "i32": 4, "f32": 4, "u64": 8, "f64": 8}.get(f["type"])
        if size is None:
            size = layout["structs"][f["type"]]["size"]
        end += size * f["count"]
    if end != layout["size"]:
        raise ValueError(f"{topic}: fields end at {end}, payload has {layout['size']}")


def validate(path):
    counts = Counter()
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary section (the tap did not finish)")
        # A channel that stands for a stream whose raw samples are not in the file (the JPEG
        # camera frames, metadata raw_frames: none) counts as that stream.
        stands_for = {cid: ch.metadata["stream"] for cid, ch in summary.channels.items()
                      if ch.metadata.get("raw_frames") == "none" and "stream" in ch.metadata}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            if ch.message_encoding == "robotcell.raw":
                check_layout(ch.topic, json.loads(schema.data))
            elif ch.message_encoding == "json" and schema.name not in FOXGLOVE | OURS:
                raise ValueError(f"{ch.topic}: schema {schema.name} is neither a Foxglove well-known one nor ours")
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            if channel.message_encoding == "robotcell.raw":
                size = json.loads(schema.data)["size"]
                if len(message.data) != size:
                    raise ValueError(f"{channel.topic}: {len(message.data)} bytes, schema says {size}")
            else:
                value = json.loads(message.data)
                if channel.id in stands_for:
                    counts[stands_for[channel.id]] += 1
                    if value.get("format") != channel.metadata.get("format") or "robotcell" not in value:
                        raise ValueError(f"{channel.topic}: a frame is not {channel.metadata.get('format')} with its robotcell fields")
                if schema.name in OURS:
                    missing = set(json.loads(schema.data)["required"]) - set(value)
                    if missing:
                        raise ValueError(f"{channel.topic}: a message lacks {sorted(missing)}")
        tap = {}
        for meta in reader.iter_metadata():
            if meta.name == "robotcell.tap.counts":
                tap = meta.metadata
        for key, value in tap.items():
            if key.endswith("/received") and counts[key[: -len("/received")]] != int(value):
                raise ValueError(f"{key} = {value} but the file holds {counts[key[:-9]]} messages")
    return counts


def main(paths):
    if not paths:
        print(__doc__)
        return 2
    for p in paths:
        try:
            counts = validate(p)
        except Exception as e:  # report any reader failure as the file's fault
            print(f"{p}: INVALID: {type(e).__name__}: {e}")
            return 1
        print(f"{p}: ok, " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
