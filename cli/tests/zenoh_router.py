"""A Zenoh router for cli/tests/fleet.rs, from the Python `eclipse-zenoh` package (the bridges
and `ecoself fleet` are Rust's zenoh; the router between them is another build): listens on
ENDPOINT, multicast scouting off, prints `router up`, runs until SIGTERM.

usage: zenoh_router.py ENDPOINT
"""
import json
import signal
import sys
import threading

import zenoh

conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/enabled", "false")
# No shared-memory transport: it would leave its segment in /dev/shm.
conf.insert_json5("transport/shared_memory/enabled", "false")
session = zenoh.open(conf)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
print("router up", flush=True)
stop.wait()
session.close()
