#!/usr/bin/env python3
"""Asks ecoselfd for a prediction over iceoryx2 and prints the reply as JSON.

    python predict.py [--root /run/ecoself/iceoryx2] [--prefix ecoself_] [--timeout 5] Q1 Q2 ...

How a controller in Python should ask (ipc.Requester): send the request on the
request-response service, then notify the "requested" event so the daemon's prediction
thread answers at once, and sleep on the "answered" event until the reply is there
(docs/io.md, "Services"). Output:
the reply's fields (NaN -> null).
"""

import argparse
import json
import sys

import ecoself_shm as shm
from ipc import Requester, node, placement_arguments
from read_model import to_plain


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    placement_arguments(ap)
    ap.add_argument("q", type=float, nargs="+")
    args = ap.parse_args()
    predictions = Requester(
        node(args),
        shm.SERVICE_PREDICT,
        shm.PredictionRequest,
        shm.PredictionReply,
        shm.SERVICE_PREDICT_REQUESTED,
        shm.SERVICE_PREDICT_ANSWERED,
    )
    request = shm.PredictionRequest(format_version=shm.FORMAT_VERSION, n_joints=len(args.q), request_id=1)
    for i, v in enumerate(args.q):
        request.q[i] = v
    reply = predictions.ask(request, args.timeout)
    if reply is None:
        print(f"no reply within {args.timeout} s", file=sys.stderr)
        return 1
    json.dump(to_plain(reply), sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
