"""A second reader and writer of the daemon's sample buffer on disk (`buffer.json` and
`buffer.journal`), written from docs/daemon.md ("The buffer on disk") alone, with the
standard library's json: daemon/tests/buffer_journal.rs checks it against the daemon's own.

    python3 buffer_journal.py read DIR    prints the buffer the two files hold
    python3 buffer_journal.py write DIR   rewrites both, appends changes and a torn line,
                                          and prints the buffer they now hold

The buffer is printed as {"next_seq": N, "entries": [ENTRY, ...]}.
"""

import json
import os
import sys

TAGS = ("home", "random")


def check_entry(e, place):
    keys = {"seq", "time_ns", "tag", "q", "pixels"}
    if set(e) - {"approach", "pixel_sigma"} != keys:
        raise ValueError(f"{place}: keys {sorted(e)}")
    approach = e.get("approach", [])
    if approach and (len(approach) != len(e["q"]) or any(s not in (1, -1, 0) for s in approach)):
        raise ValueError(f"{place}: approach {approach!r}")
    sigma = e.get("pixel_sigma", [])
    if sigma and (len(sigma) != len(e["pixels"]) or not all(0 < s < float("inf") for s in sigma)):
        raise ValueError(f"{place}: pixel_sigma {sigma!r}")
    tag = e["tag"]
    if tag not in TAGS and not (tag.startswith("arc") and tag[3:].isdigit()):
        raise ValueError(f"{place}: tag {tag!r}")
    numbers = list(e["q"]) + [v for p in e["pixels"] if p is not None for v in p]
    if any(v != v or v in (float("inf"), float("-inf")) for v in numbers):
        raise ValueError(f"{place}: non-finite value")
    return e


def read(directory):
    entries, next_seq = [], 0
    path = os.path.join(directory, "buffer.json")
    if os.path.exists(path):
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
        if doc.get("format") != "ecoself-buffer" or doc.get("format_version") not in (1, 2, 3):
            raise ValueError("not an ecoself-buffer version 1 to 3 file")
        entries = [check_entry(e, f"entries[{i}]") for i, e in enumerate(doc["entries"])]
        next_seq = doc["next_seq"]
    path = os.path.join(directory, "buffer.journal")
    text = ""
    if os.path.exists(path):
        with open(path, encoding="utf-8") as f:
            text = f.read()
    whole = text[: text.rfind("\n") + 1]  # what follows the last newline is a torn line
    for number, line in enumerate(whole.splitlines(), start=1):
        (kind, value), = json.loads(line).items()
        if kind == "added":
            e = check_entry(value, f"line {number}")
            if e["seq"] >= next_seq:
                entries.append(e)
                next_seq = e["seq"] + 1
        elif kind == "evicted":
            entries = [e for e in entries if e["seq"] != value]
        elif kind == "forgot_before":
            entries = [e for e in entries if e["seq"] >= value]
        else:
            raise ValueError(f"line {number}: unknown change {kind!r}")
    return {"next_seq": next_seq, "entries": entries}


def write(directory):
    """Rewrites the buffer as a snapshot in this program's own spelling (indented, keys in
    another order), then appends one change of each kind, an `added` already in (which must
    change nothing), and a torn line."""
    buffer = read(directory)
    entries = buffer["entries"]
    snapshot = {
        "entries": [dict(reversed(list(e.items()))) for e in entries],
        "next_seq": buffer["next_seq"],
        "format_version": 3,
        "format": "ecoself-buffer",
    }
    with open(os.path.join(directory, "buffer.json"), "w", encoding="utf-8") as f:
        json.dump(snapshot, f, indent=2)
    last = entries[-1]
    added = {
        "seq": buffer["next_seq"] + 3,
        "time_ns": last["time_ns"] + 1_000_000,
        "tag": "arc2",
        "q": [v + 0.125 for v in last["q"]],
        "pixels": [None] + [[320.5, 240.25]] * (len(last["pixels"]) - 1),
        "approach": [-1, 0] + [1] * (len(last["q"]) - 2),
        "pixel_sigma": [0.75] * len(last["pixels"]),
    }
    changes = [
        {"added": entries[0]},
        {"evicted": entries[1]["seq"]},
        {"added": added},
        {"forgot_before": entries[1]["seq"] + 2},
    ]
    with open(os.path.join(directory, "buffer.journal"), "w", encoding="utf-8") as f:
        for c in changes:
            f.write(json.dumps(c) + "\n")
        f.write('{"added": {"seq": ')
    return read(directory)


if __name__ == "__main__":
    command, directory = sys.argv[1], sys.argv[2]
    result = {"read": read, "write": write}[command](directory)
    json.dump(result, sys.stdout)
