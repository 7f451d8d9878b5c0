#!/usr/bin/env python3
"""Independent MCAP writer and decoder for the transition-log interop tests.

Uses only the official `mcap` Python package and `mcap-ros2-support` (their own ros2msg parser
and CDR encoder/decoder). The schema is the one an mpcnav recording carries (its single
definition is the Rust writer's), read from that file, never copied here.

  mcap_interop.py write PATH N zstd|lz4|none SCHEMA_FROM.mcap
      write N transitions with the schema of the recording SCHEMA_FROM, print them as JSON
  mcap_interop.py decode PATH
      decode every message by the file's own schema, print JSON
"""
import json
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer

def recorded_schema(path):
    """The (name, text) of the transition schema an mpcnav recording carries: the one
    definition of it is the Rust writer's, so this script reads it instead of keeping a copy."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = list(summary.schemas.values()) if summary else []
    if len(schemas) != 1:
        sys.exit(f"{path}: expected one schema, found {len(schemas)}")
    return schemas[0].name, schemas[0].data.decode()


def field_names(schema_text):
    """The message's field names in order: every `type name` line (constants `type NAME=v` and
    comments are not fields)."""
    names = []
    for line in schema_text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line and "=" not in line:
            names.append(line.split()[1])
    return names


def transition(i):
    """Message i; every float is a multiple of 1/8, exact in float32."""
    observation = [(k - 12) / 8 + i / 4 for k in range(24)]
    return {
        "actor_id": i % 3,
        "episode": 1000 + i,
        "step": i,
        "observation": observation,
        "action": [(i % 5) / 4 - 0.5, -0.25],
        "reward": [0.0, 100.0, -100.0][i % 3],
        "next_observation": [x + 0.125 for x in observation],
        "terminal": i % 4 == 3,
        "truncated": i % 5 == 4,
        "source": i % 3,
        "policy_version": 2**40 + i,
    }


def write(path, n, compression, schema_from):
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    messages = [transition(i) for i in range(n)]
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=4096, compression=kind[compression])
        writer.add_metadata("mpcnav.run", {
            "world": "python-world", "seed": "3", "algorithm": "td3", "eps0": "0.5",
            "project_version": "python-interop", "schema_version": "1",
            "created_unix_ns": "1700000000000000000",
        })
        schema = writer.register_msgdef(*recorded_schema(schema_from))
        for i, m in enumerate(messages):
            t = 1_700_000_000_000_000_000 + i * 1000
            writer.write_message("/python/transitions", schema, m, log_time=t, publish_time=t, sequence=i)
        writer.finish()
    json.dump({"messages": messages}, sys.stdout)


def decode(path):
    out = {"messages": [], "metadata": {}, "schemas": set(), "encodings": set()}
    fields = field_names(recorded_schema(path)[1])
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out["schemas"].add(f"{schema.name}/{schema.encoding}")
            out["encodings"].add(channel.message_encoding)
            row = {name: getattr(decoded, name) for name in fields}
            row["log_time"] = message.log_time
            out["messages"].append(row)
        for record in reader.iter_metadata():
            out["metadata"][record.name] = dict(record.metadata)
    out["schemas"] = sorted(out["schemas"])
    out["encodings"] = sorted(out["encodings"])
    json.dump(out, sys.stdout, default=list)


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "write":
        write(sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5])
    elif len(sys.argv) == 3 and sys.argv[1] == "decode":
        decode(sys.argv[2])
    else:
        sys.exit(__doc__)
