#!/usr/bin/env python3
"""Hole 3 of issue 13, from a C-core client: errors that echo a huge input
must arrive as INVALID_ARGUMENT, not as grpcio's RESOURCE_EXHAUSTED
"received metadata size exceeds hard limit".

Usage: grpcio_check.py HOST:PORT. Needs only `grpcio`: requests are encoded
by hand (a few length-delimited fields), so no generated stubs are needed.
"""
import sys

import grpc


def varint(n):
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | 0x80 if n else b)
        if not n:
            return bytes(out)


def field(number, data):
    """A length-delimited protobuf field."""
    if isinstance(data, str):
        data = data.encode()
    return varint(number << 3 | 2) + varint(len(data)) + data


def case_spec(preset=None, scene_toml=None, overrides=()):
    body = field(1, preset) if preset is not None else field(2, scene_toml)
    return body + b"".join(field(4, o) for o in overrides)


def main():
    addr = sys.argv[1]
    channel = grpc.insecure_channel(addr)
    grpc.channel_ready_future(channel).result(timeout=20)
    submit = channel.unary_unary("/mpflow.v1.Simulations/SubmitCase")
    validate = channel.unary_unary("/mpflow.v1.Simulations/ValidateCase")
    list_jobs = channel.unary_unary("/mpflow.v1.Simulations/ListJobs")
    deep = 'name = "deep"\nx = ' + "[" * 20000 + "]" * 20000 + "\n"
    checks = [
        ("a 20 kB override key", submit, field(1, case_spec("hydrostatic-column", overrides=["k" * 20000 + "=1"])), "case.overrides[0]"),
        ("an unknown 250-byte key", validate, field(1, case_spec("hydrostatic-column", overrides=["k" * 250 + "=1"])), None),
        ("a 20 000-deep TOML value", submit, field(1, case_spec(scene_toml=deep)), None),
        ("a 3 MB idempotency key", submit, field(1, case_spec("dam-break")) + field(3, "k" * (3 << 20)), "idempotency_key"),
        ("page_token garbage", list_jobs, field(3, "garbage"), "page_token"),
        ("page_token -1", list_jobs, field(3, "-1"), "page_token"),
    ]
    for name, rpc, request, want_field in checks:
        try:
            rpc(request, timeout=30)
        except grpc.RpcError as e:
            code, details = e.code(), e.details() or ""
            meta = e.trailing_metadata() or ()
            meta_bytes = sum(len(k) + len(v) for k, v in meta)
            got_field = dict(meta).get("mpflow-field")
            assert code == grpc.StatusCode.INVALID_ARGUMENT, (name, code, details[:300])
            assert len(details.encode()) < 1024, (name, len(details))
            assert meta_bytes < 1024, (name, meta_bytes)
            if want_field is not None:
                assert got_field == want_field, (name, got_field)
            print("grpcio: %-26s INVALID_ARGUMENT, message %4d B, metadata %3d B, field %.40s" % (
                name, len(details.encode()), meta_bytes, got_field))
        else:
            raise AssertionError("%s was accepted" % name)


if __name__ == "__main__":
    main()
