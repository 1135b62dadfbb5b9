#!/usr/bin/env python3
"""An independent Zenoh client for iard's channels (eclipse-zenoh, Python's own Zenoh
implementation binding, and Google's protobuf runtime): subscribes to KEY, decodes each
payload as the message its Zenoh encoding's schema names, from the FileDescriptorSet in
FDS, and prints one JSON line per message. With --get, queries KEY once instead and
prints the reply (or the error reply) as one JSON line.

Used by tests/ecosystem (a separate process, a separate implementation)."""
import argparse
import json
import sys
import time

import zenoh
from google.protobuf import descriptor_pool, descriptor_pb2, json_format, message_factory


def classes(fds_path):
    fds = descriptor_pb2.FileDescriptorSet()
    with open(fds_path, "rb") as f:
        fds.ParseFromString(f.read())
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return lambda name: message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def decode(cls_of, sample):
    enc = str(sample.encoding)  # e.g. "application/protobuf;iar.v1.PositionBatch"
    mime, _, schema = enc.partition(";")
    if mime != "application/protobuf" or not schema:
        raise SystemExit(f"unexpected encoding {enc!r} on {sample.key_expr}")
    msg = cls_of(schema)()
    msg.ParseFromString(bytes(sample.payload.to_bytes()))
    return schema, json_format.MessageToDict(msg, preserving_proto_field_name=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--fds", required=True)
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--get", action="store_true")
    a = ap.parse_args()
    cls_of = classes(a.fds)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        if a.get:
            for reply in session.get(a.key, timeout=a.seconds):
                if reply.ok is not None:
                    schema, body = decode(cls_of, reply.ok)
                    print(json.dumps({"key": str(reply.ok.key_expr), "schema": schema, "ok": body}))
                else:
                    print(json.dumps({"err": bytes(reply.err.payload.to_bytes()).decode("utf-8", "replace")}))
                sys.stdout.flush()
                return
            print(json.dumps({"none": True}))
            return
        sub = session.declare_subscriber(a.key)
        print(json.dumps({"ready": True}), flush=True)
        deadline = time.monotonic() + a.seconds
        n = 0
        while n < a.count and time.monotonic() < deadline:
            s = sub.try_recv()
            if s is None:
                time.sleep(0.002)
                continue
            schema, body = decode(cls_of, s)
            print(json.dumps({"key": str(s.key_expr), "schema": schema, "msg": body}), flush=True)
            n += 1


if __name__ == "__main__":
    main()
