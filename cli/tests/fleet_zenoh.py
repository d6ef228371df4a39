"""The independent Zenoh client of cli/tests/fleet.rs: the Python `eclipse-zenoh` package,
written from docs/fleet.md. Connects to ENDPOINT, reads robot ROBOT's model, models,
status and a prediction by query, then prints `ready`, subscribes to its events and status, and prints one
JSON line with what it got once an event for model WANT_VERSION and three status messages
arrived (or after 20 s).

usage: fleet_zenoh.py ENDPOINT ROBOT WANT_VERSION
"""
import json
import sys
import threading
import time

import zenoh

endpoint, robot, want = sys.argv[1], sys.argv[2], int(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
# No shared-memory transport: it would leave its segment in /dev/shm.
conf.insert_json5("transport/shared_memory/enabled", "false")
session = zenoh.open(conf)
key = f"ecoself/{robot}"


def get(selector):
    """The first reply to `selector`: ("ok", text) or ("err", text); None if none came."""
    for reply in session.get(selector, timeout=2.0):
        if reply.ok is not None:
            return ["ok", reply.ok.payload.to_string()]
        return ["err", reply.err.payload.to_string()]
    return None


deadline = time.monotonic() + 20
model = None
while model is None and time.monotonic() < deadline:
    got = get(f"{key}/model")
    if got and got[0] == "ok":
        model = json.loads(got[1])
    else:
        time.sleep(0.1)
result = {
    "model": model,
    "models": json.loads(get(f"{key}/models")[1]),
    "unknown_version": get(f"{key}/model?version=999"),
    "bad_version": get(f"{key}/model?version=abc"),
    "prediction": get(f"{key}/predict?q=0.1,-0.2,0.3,0.4"),
    "prediction_not_a_number": get(f"{key}/predict?q=0.1,abc"),
    "prediction_two_joints": get(f"{key}/predict?q=0.1,0.2"),
    "status_query": None,
    "status": [],
    "events": [],
    "keys": [],
}
while result["status_query"] is None and time.monotonic() < deadline:
    got = get(f"{key}/status")
    if got and got[0] == "ok":
        result["status_query"] = json.loads(got[1])
    else:
        time.sleep(0.1)

model_seen = threading.Event()
lock = threading.Lock()


def on_event(sample):
    event = json.loads(sample.payload.to_string())
    event["received_unix_ms"] = time.time() * 1000
    with lock:
        result["events"].append(event)
    if event.get("event") == "model" and event.get("version") == want:
        model_seen.set()


def on_status(sample):
    with lock:
        result["status"].append(json.loads(sample.payload.to_string()))


def on_any(sample):
    with lock:
        result["keys"].append(str(sample.key_expr))


everything = session.declare_subscriber("ecoself/**", on_any)
events = session.declare_subscriber(f"{key}/events", on_event)
status = session.declare_subscriber(f"{key}/status", on_status)
print("ready", flush=True)
model_seen.wait(max(0.0, deadline - time.monotonic()))
while time.monotonic() < deadline:
    with lock:
        if len(result["status"]) >= 3:
            break
    time.sleep(0.05)
with lock:
    new_model = get(f"{key}/model")
    result["new_model"] = json.loads(new_model[1]) if new_model and new_model[0] == "ok" else new_model
    print(json.dumps(result), flush=True)
events.undeclare()
status.undeclare()
everything.undeclare()
session.close()
