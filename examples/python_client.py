#!/usr/bin/env python3
"""Submit a case to `mpflow serve` and print its events as they arrive.

Set-up (the stubs are generated from proto/ at start, into a temp folder):

    python3 -m venv .venv && .venv/bin/pip install grpcio grpcio-tools
    .venv/bin/python examples/python_client.py free-overfall \
        --set mesh.cell=0.03 --set particles.per_element=4 --set time.end=0.5

Options: --addr HOST:PORT (default 127.0.0.1:50051), --token TOKEN when the
server requires one, --toml FILE to send a scene file instead of a preset.
Exits 0 when the job succeeds and prints its metrics.
"""
import argparse
import importlib.resources
import os
import sys
import tempfile


def load_stubs():
    """Generates the Python modules of simulations.proto and imports them."""
    from grpc_tools import protoc

    here = os.path.dirname(os.path.abspath(__file__))
    proto_root = os.path.join(here, "..", "proto")
    well_known = str(importlib.resources.files("grpc_tools") / "_proto")
    out = tempfile.mkdtemp(prefix="mpflow-stubs-")
    rc = protoc.main([
        "protoc", f"-I{proto_root}", f"-I{well_known}",
        f"--python_out={out}", f"--grpc_python_out={out}",
        os.path.join(proto_root, "mpflow", "v1", "simulations.proto"),
    ])
    if rc != 0:
        sys.exit("generating the stubs failed")
    sys.path.insert(0, out)
    from mpflow.v1 import simulations_pb2, simulations_pb2_grpc  # noqa: E402
    return simulations_pb2, simulations_pb2_grpc


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", help="preset name, e.g. free-overfall")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scene override")
    ap.add_argument("--toml", metavar="FILE", help="send this scene file instead of the preset")
    ap.add_argument("--addr", default="127.0.0.1:50051")
    ap.add_argument("--token")
    args = ap.parse_args()

    import grpc
    pb, rpc = load_stubs()
    metadata = [("authorization", f"Bearer {args.token}")] if args.token else []
    with grpc.insecure_channel(args.addr) as channel:
        stub = rpc.SimulationsStub(channel)
        case = pb.CaseSpec(overrides=args.set)
        if args.toml:
            case.scene_toml = open(args.toml).read()
        else:
            case.preset = args.case
        try:
            plan = stub.ValidateCase(pb.ValidateCaseRequest(case=case), metadata=metadata)
            print(f"plan: {plan.steps} steps, dt {plan.dt:.3e} s, up to {plan.peak_particles} points, "
                  f"about {plan.estimated_seconds:.1f} s")
            job = stub.SubmitCase(pb.SubmitCaseRequest(case=case), metadata=metadata)
        except grpc.RpcError as e:
            sys.exit(f"refused: {e.code().name}: {e.details()}")
        print(f"job {job.id}: {pb.JobState.Name(job.state)}")
        final = None
        for ev in stub.WatchJob(pb.WatchJobRequest(id=job.id), metadata=metadata):
            kind = ev.WhichOneof("event")
            if kind == "job":
                print(f"state {pb.JobState.Name(ev.job.state)}")
            elif kind == "progress":
                p = ev.progress
                print(f"  t = {p.time:.3f}/{p.end_time:.3f} s  step {p.step}  {p.particles} points  "
                      f"{p.steps_per_second:.0f} steps/s  eta {p.eta_seconds:.1f} s")
            elif kind == "profile":
                s = ev.profile
                print(f"  section {s.name} at t = {s.t:.3f} s: depth {s.depth:.4f} m, {len(s.points)} points")
            elif kind == "finished":
                final = ev.finished
        state = pb.JobState.Name(final.state) if final else "unknown"
        print(f"finished: {state} {final.error if final else ''}".rstrip())
        if state != "SUCCEEDED":
            return 1
        result = stub.GetResult(pb.GetResultRequest(id=job.id), metadata=metadata)
        for m in result.metrics:
            ref = f" (reference {m.reference:.5g})" if m.HasField("reference") else ""
            print(f"  {m.name} = {m.value:.5g}{ref}")
        print(f"  {result.steps} steps in {result.wall_seconds:.2f} s, "
              f"{result.particle_steps_per_second / 1e6:.2f} M particle-steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
