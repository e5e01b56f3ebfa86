#!/usr/bin/env python3
"""Writes the FileDescriptorSet of Spot's API that kitpick's `kitpick-spot-api` crate builds from.

Run by hand (not by the build) when moving to another Spot API release:

    python3 -m venv /tmp/bosdyn && /tmp/bosdyn/bin/pip install bosdyn-api==5.2.0
    /tmp/bosdyn/bin/python tools/extract_spot_api.py third_party/bosdyn/spot_api.fds

The pip package `bosdyn-api` ships every `.proto` file compiled into its
`*_pb2.py` modules; each module's `DESCRIPTOR.serialized_pb` is the
`FileDescriptorProto` of one file, unmodified. We keep the service files the
server and the driver use and everything they import (including
`google/protobuf/*`, which prost-build needs to resolve the well-known types),
in dependency order.
"""
import importlib
import sys

from google.protobuf import descriptor_pb2

# The services kitpick serves and calls; their dependencies come along.
SERVICES = [
    "bosdyn.api.auth_service_pb2",
    "bosdyn.api.directory_service_pb2",
    "bosdyn.api.time_sync_service_pb2",
    "bosdyn.api.robot_id_service_pb2",
    "bosdyn.api.estop_service_pb2",
    "bosdyn.api.lease_service_pb2",
    "bosdyn.api.power_service_pb2",
    "bosdyn.api.robot_state_service_pb2",
    "bosdyn.api.robot_command_service_pb2",
    "bosdyn.api.image_service_pb2",
]


def main() -> int:
    if len(sys.argv) != 2:
        print("usage: extract_spot_api.py OUT.fds", file=sys.stderr)
        return 2
    out = sys.argv[1]
    ordered = []  # FileDescriptor objects, dependencies first
    seen = set()

    def visit(fd):
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            visit(dep)
        ordered.append(fd)

    for module in SERVICES:
        visit(importlib.import_module(module).DESCRIPTOR)

    fds = descriptor_pb2.FileDescriptorSet()
    for fd in ordered:
        proto = fds.file.add()
        proto.ParseFromString(fd.serialized_pb)
    with open(out, "wb") as f:
        f.write(fds.SerializeToString())
    services = sum(len(p.service) for p in fds.file)
    from importlib.metadata import version as package_version

    version = package_version("bosdyn-api")
    print(f"wrote {out}: {len(fds.file)} files, {services} services (bosdyn-api {version})")
    for p in fds.file:
        print(f"  {p.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
