#!/usr/bin/env python3
"""An independent MCAP reader for iard's recordings (Foxglove's Python `mcap` with
`mcap-protobuf-support`): reads FILE, decodes every message against the protobuf schema
its channel names (the FileDescriptorSet in the schema record), and prints a JSON
summary: per topic, the schema name, the message count and the first and last message
as dicts. Exits 1 on any record or message that does not decode.

Used by tests/ecosystem (a separate process, a separate implementation)."""
import json
import sys

from google.protobuf import json_format
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main():
    path = sys.argv[1]
    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, proto in reader.iter_decoded_messages():
            t = out.setdefault(channel.topic, {
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding,
                "count": 0,
            })
            if proto.DESCRIPTOR.full_name != schema.name:
                print(f"{channel.topic}: decoded as {proto.DESCRIPTOR.full_name}, schema {schema.name}", file=sys.stderr)
                sys.exit(1)
            d = json_format.MessageToDict(proto, preserving_proto_field_name=True)
            if t["count"] == 0:
                t["first"] = d
                t["first_log_time_ns"] = message.log_time
            t["last"] = d
            t["last_log_time_ns"] = message.log_time
            t["count"] += 1
    print(json.dumps(out))


if __name__ == "__main__":
    main()
