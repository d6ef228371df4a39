#!/usr/bin/env python3
"""Tells ecoselfd the mass of the tool the robot now holds, over iceoryx2; prints the reply as JSON.

    python tool.py [--root /run/ecoself/iceoryx2] [--prefix ecoself_] [--timeout 5] [--expect V] MASS_KG

A controller that grips a tool (or releases it: MASS_KG 0) reports the mass now held at the
tool point. If the active model learnt compliance, the daemon makes a new model version that
bends under that mass; --expect V (default 0 = any) is the active model version the
controller means, refused with VERSION_MISMATCH when another is active (docs/io.md).

As predict.py does for predictions (ipc.Requester): send the request, notify the
"requested" event, and sleep on the "answered" event until the reply is there (the daemon
answers tool requests in its loop, every 5 ms). Output: the reply's fields, plus
"status_name" (the TOOL_* name of the status, null for an unknown code).
"""

import argparse
import json
import sys

import ecoself_shm as shm
from ipc import Requester, node, placement_arguments
from read_model import to_plain


def status_name(code):
    """The TOOL_* constant whose value is `code`, or None for an unknown code."""
    names = [n for n in dir(shm) if n.startswith("TOOL_") and getattr(shm, n) == code]
    return names[0] if names else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    placement_arguments(ap)
    ap.add_argument("--expect", type=int, default=0, help="active model version meant (0 = any)")
    ap.add_argument("mass_kg", type=float, help="mass now held at the tool point, kg (0 = released)")
    args = ap.parse_args()
    if args.expect < 0:
        ap.error("--expect must be >= 0")
    tools = Requester(
        node(args), shm.SERVICE_TOOL, shm.ToolRequest, shm.ToolReply, shm.SERVICE_TOOL_REQUESTED, shm.SERVICE_TOOL_ANSWERED
    )
    request = shm.ToolRequest(
        format_version=shm.FORMAT_VERSION, reserved=0, request_id=1, expected_version=args.expect, tool_mass_kg=args.mass_kg
    )
    reply = tools.ask(request, args.timeout)
    if reply is None:
        print(f"no reply within {args.timeout} s", file=sys.stderr)
        return 1
    out = to_plain(reply)
    out["status_name"] = status_name(reply.status)
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
