#!/usr/bin/env python3
"""Asks ecoselfd for a prediction over iceoryx2 and prints the reply as JSON.

    python predict.py [--root /run/ecoself/iceoryx2] [--prefix ecoself_] [--timeout 5] Q1 Q2 ...

How a controller in Python should ask: send the request on the request-response service,
then notify the "requested" event so the daemon's prediction thread answers at once, and
sleep on the "answered" event until the reply is there (docs/io.md, "Services"). Output:
the reply's fields (NaN -> null).
"""

import argparse
import json
import sys
import time

import iceoryx2 as iox2

import ecoself_shm as shm
from read_model import to_plain


class Predictor:
    """A prediction client that signals its requests and sleeps until they are answered."""

    def __init__(self, node):
        service = (
            node.service_builder(iox2.ServiceName.new(shm.SERVICE_PREDICT))
            .request_response(shm.PredictionRequest, shm.PredictionReply)
            .open()
        )
        self.client = service.client_builder().create()
        event = lambda name: node.service_builder(iox2.ServiceName.new(name)).event().open()
        self.requested = event(shm.SERVICE_PREDICT_REQUESTED).notifier_builder().create()
        # Created before the first request, so no "answered" signal is missed.
        self.answered = event(shm.SERVICE_PREDICT_ANSWERED).listener_builder().create()

    def ask(self, request_id, q, timeout):
        request = shm.PredictionRequest(format_version=shm.FORMAT_VERSION, n_joints=len(q), request_id=request_id)
        for i, v in enumerate(q):
            request.q[i] = v
        deadline = time.monotonic() + timeout
        pending = self.client.send_copy(request)
        self.requested.notify()
        while True:
            response = pending.receive()
            if response is not None:
                return shm.PredictionReply.from_buffer_copy(response.payload().contents)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.answered.timed_wait(iox2.Duration.from_secs_f64(left))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="/run/ecoself/iceoryx2")
    ap.add_argument("--prefix", default="ecoself_")
    ap.add_argument("--timeout", type=float, default=5.0)
    ap.add_argument("q", type=float, nargs="+")
    args = ap.parse_args()

    config = iox2.config.default()
    root = args.root if args.root.endswith("/") else args.root + "/"
    config.global_cfg.root_path = iox2.Path.new(root)
    config.global_cfg.prefix = iox2.FileName.new(args.prefix)
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    predictor = Predictor(node)
    reply = predictor.ask(1, args.q, args.timeout)
    if reply is None:
        print(f"no reply within {args.timeout} s", file=sys.stderr)
        return 1
    json.dump(to_plain(reply), sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
