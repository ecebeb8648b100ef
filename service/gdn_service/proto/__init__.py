"""The gRPC API's .proto (gdn/v1/grasp_service.proto) and its generated Python code.

The generated modules are committed (`gdn proto` rewrites them; tests/service/test_grpc_proto.py
fails when they drift from the .proto): `gdn_service.proto.gdn.v1.grasp_service_pb2` (messages)
and `…_pb2_grpc` (stubs and servicer). They are generated with the include path `service/`, so
their imports are the importable `gdn_service.proto.gdn.v1`, not a bare `gdn.v1`.
"""

from __future__ import annotations

from pathlib import Path

SERVICE_ROOT = Path(__file__).resolve().parents[2]  # service/: the include path of protoc
PROTO_FILE = Path(__file__).resolve().parent / "gdn" / "v1" / "grasp_service.proto"
GENERATED = ("grasp_service_pb2.py", "grasp_service_pb2_grpc.py")


def generate(out_root: Path) -> list[Path]:
    """Run grpc_tools.protoc on the .proto; the generated modules land under
    `out_root/gdn_service/proto/gdn/v1/` (out_root = SERVICE_ROOT: in place). Needs grpcio-tools
    (the dev extra)."""
    import importlib.resources

    from grpc_tools import protoc

    well_known = importlib.resources.files("grpc_tools") / "_proto"  # google/protobuf/*.proto
    out_root.mkdir(parents=True, exist_ok=True)
    rel = PROTO_FILE.relative_to(SERVICE_ROOT).as_posix()
    args = [
        "grpc_tools.protoc",
        f"-I{SERVICE_ROOT}",
        f"-I{well_known}",
        f"--python_out={out_root}",
        f"--grpc_python_out={out_root}",
        rel,
    ]
    # protoc resolves the file against the include path; run from SERVICE_ROOT so `rel` is found
    import os

    cwd = os.getcwd()
    try:
        os.chdir(SERVICE_ROOT)
        status = protoc.main(args)
    finally:
        os.chdir(cwd)
    if status != 0:
        raise RuntimeError(f"protoc failed ({status}) on {PROTO_FILE}")
    folder = out_root / PROTO_FILE.parent.relative_to(SERVICE_ROOT)
    return [folder / name for name in GENERATED]
