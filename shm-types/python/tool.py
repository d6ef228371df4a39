#!/usr/bin/env python3
"""Tells ecoselfd the mass of the tool the robot now holds, over iceoryx2; prints the reply as JSON.

    python tool.py [--root /run/ecoself/iceoryx2] [--prefix ecoself_] [--timeout 5] [--expect V] MASS_KG

A controller that grips a tool (or releases it: MASS_KG 0) reports the mass now held at the
tool point. If the active model learnt compliance, the daemon makes a new model version that
bends under that mass; --expect V (default 0 = any) is the active model version the
controller means, refused with VERSION_MISMATCH when another is active (docs/io.md).

As predict.py does for predictions: send the request on the request-response service, then
notify the "requested" event, and sleep on the "answered" event until the reply is there
(the daemon answers tool requests in its loop, every 5 ms). Output: the reply's fields, plus
"status_name" (the TOOL_* name of the status, null for an unknown code).
"""

import argparse
import json
import sys
import time

import iceoryx2 as iox2

import ecoself_shm as shm
from read_model import to_plain


class ToolClient:
    """A tool client that signals its requests and sleeps until they are answered."""

    def __init__(self, node):
        service = (
            node.service_builder(iox2.ServiceName.new(shm.SERVICE_TOOL))
            .request_response(shm.ToolRequest, shm.ToolReply)
            .open()
        )
        self.client = service.client_builder().create()
        event = lambda name: node.service_builder(iox2.ServiceName.new(name)).event().open()
        self.requested = event(shm.SERVICE_TOOL_REQUESTED).notifier_builder().create()
        # Created before the first request, so no "answered" signal is missed.
        self.answered = event(shm.SERVICE_TOOL_ANSWERED).listener_builder().create()

    def tell(self, request_id, expected_version, tool_mass_kg, timeout):
        request = shm.ToolRequest(
            format_version=shm.FORMAT_VERSION,
            reserved=0,
            request_id=request_id,
            expected_version=expected_version,
            tool_mass_kg=tool_mass_kg,
        )
        deadline = time.monotonic() + timeout
        pending = self.client.send_copy(request)
        self.requested.notify()
        while True:
            response = pending.receive()
            if response is not None:
                return shm.ToolReply.from_buffer_copy(response.payload().contents)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.answered.timed_wait(iox2.Duration.from_secs_f64(left))


def status_name(code):
    """The TOOL_* constant whose value is `code`, or None for an unknown code."""
    names = [n for n in dir(shm) if n.startswith("TOOL_") and getattr(shm, n) == code]
    return names[0] if names else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="/run/ecoself/iceoryx2")
    ap.add_argument("--prefix", default="ecoself_")
    ap.add_argument("--timeout", type=float, default=5.0)
    ap.add_argument("--expect", type=int, default=0, help="active model version meant (0 = any)")
    ap.add_argument("mass_kg", type=float, help="mass now held at the tool point, kg (0 = released)")
    args = ap.parse_args()
    if args.expect < 0:
        ap.error("--expect must be >= 0")

    config = iox2.config.default()
    root = args.root if args.root.endswith("/") else args.root + "/"
    config.global_cfg.root_path = iox2.Path.new(root)
    config.global_cfg.prefix = iox2.FileName.new(args.prefix)
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    client = ToolClient(node)
    reply = client.tell(1, args.expect, args.mass_kg, args.timeout)
    if reply is None:
        print(f"no reply within {args.timeout} s", file=sys.stderr)
        return 1
    out = to_plain(reply)
    out["status_name"] = status_name(reply.status)
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
