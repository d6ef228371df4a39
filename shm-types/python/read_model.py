#!/usr/bin/env python3
"""Reads ecoselfd's active model over iceoryx2 and prints it as JSON.

    python read_model.py [--root /run/ecoself/iceoryx2] [--prefix ecoself_] [--timeout 5]

A controller started after the daemon receives the current model at once (the model service
keeps a history of one). Output: the snapshot's fields (lists for arrays, only the valid
joints and cameras), plus "extended": whether the flag EXTENDED is set (the model also
learnt backlash or compliance, which the snapshot does not carry: predict with the
prediction service, not from these joints; docs/io.md), and "sizes": ctypes sizeof of every
payload, for layout checks.
"""

import argparse
import ctypes
import json
import math
import sys
import time

import iceoryx2 as iox2

import ecoself_shm as shm
from ipc import node as ipc_node, placement_arguments


def to_plain(value):
    """ctypes value -> JSON-able value (NaN -> None)."""
    if isinstance(value, ctypes.Structure):
        return {name: to_plain(getattr(value, name)) for name, _ in value._fields_}
    if isinstance(value, ctypes.Array):
        return [to_plain(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    placement_arguments(ap)
    args = ap.parse_args()

    node = ipc_node(args)
    service = (
        node.service_builder(iox2.ServiceName.new(shm.SERVICE_MODEL))
        .publish_subscribe(shm.ModelSnapshot)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .open()
    )
    subscriber = service.subscriber_builder().create()

    deadline = time.monotonic() + args.timeout
    model = None
    while model is None and time.monotonic() < deadline:
        sample = subscriber.receive()
        if sample is not None:
            model = shm.ModelSnapshot.from_buffer_copy(sample.payload().contents)
        else:
            time.sleep(0.005)
    if model is None:
        print("no model received within %.1f s" % args.timeout, file=sys.stderr)
        return 1
    if model.format_version != shm.FORMAT_VERSION:
        print("model format version %d, expected %d" % (model.format_version, shm.FORMAT_VERSION), file=sys.stderr)
        return 1

    out = to_plain(model)
    out["joints"] = out["joints"][: model.n_joints]
    out["joints_sigma"] = out["joints_sigma"][: model.n_joints]
    out["cameras"] = out["cameras"][: model.n_cameras]
    out["extended"] = bool(model.flags & shm.MODEL_FLAG_EXTENDED)
    out["sizes"] = {p.type_name(): ctypes.sizeof(p) for p in shm.PAYLOADS}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
