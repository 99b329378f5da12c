"""A property-based fuzzer of the sweep's results store (issue 13, item 4).

Random sequences of appends (one at a time and from concurrent threads), torn
writes (a record's line cut short, as by a kill mid-write), junk lines (JSON
that is not a record, bytes that are not UTF-8), duplicated lines and
truncations of the file at a random byte, interleaved with reads.

Invariant: every record whose append completed (and that no truncation cut
away) is read back exactly once, with the one-per-id rule of the store (an ok
record is kept over a later one that is not, otherwise the last wins), and
reading never raises.  Checked after every step, both by a fresh full read
(:func:`read_results`) and by one long-lived, incremental reader.

``os.fsync`` is stubbed out here (it is 4 ms an append, and durability across
a power cut is not what a fuzzer can check); the tests in test_ensemble.py
run the store with it.
"""
import json
import os
import tempfile
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ase_granular.ensemble import JsonlStore, read_results

IDS = ["a", "b", "0123456789abcdef"]
STATUSES = ["ok", "ok", "error", "timeout"]


def is_record(value):
    return (isinstance(value, dict) and isinstance(value.get("id"), str) and value["id"] != ""
            and isinstance(value.get("status"), str))


def is_record_line(line):
    try:
        return is_record(json.loads(line.decode("utf-8")))
    except (UnicodeDecodeError, ValueError, RecursionError):
        return False


def never_a_record(junk):
    """No line of ``junk``, nor any prefix of one (a truncation may cut it), is a record.

    (A record is a JSON object, so only a prefix ending in a closing brace can be one.)"""
    return not any(is_record_line(line[:end + 1]) for line in junk.split(b"\n")
                   for end in range(len(line)) if line[end:end + 1] == b"}")


def encode(record):
    return json.dumps(record).encode()


def expected(entries):
    """What a read must return: ``entries`` are (end offset, record) in file order."""
    out = {}
    for _, record in sorted(entries, key=lambda entry: entry[0]):
        old = out.get(record["id"])
        if old is None or record["status"] == "ok" or old["status"] != "ok":
            out[record["id"]] = record
    return list(out.values())


payloads = st.one_of(st.integers(), st.floats(allow_nan=False, allow_infinity=False),
                     st.text(max_size=20), st.lists(st.integers(), max_size=3))
records = st.builds(lambda i, s, p: {"id": i, "status": s, "params": {"k": p}},
                    st.sampled_from(IDS), st.sampled_from(STATUSES), payloads)
json_junk = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                         lambda inner: st.lists(inner, max_size=3)
                         | st.dictionaries(st.sampled_from(["id", "status", "x"]), inner, max_size=3),
                         max_leaves=6)
junk = st.one_of(json_junk.map(lambda v: json.dumps(v).encode()),
                 st.binary(max_size=40),
                 st.sampled_from([b"42", b"null", b"{}", b"[]", b'"x"', b"\xff\xfe\x80",
                                  b'{"id": 3, "status": "ok"}', b'{"status": "ok"}',
                                  b'{"id": "a"}', b"[" * 5000, b"NaN"])
                 ).filter(never_a_record)
STEPS = {
    "append": st.tuples(st.just("append"), records),
    "concurrent": st.tuples(st.just("concurrent"), st.lists(records, min_size=2, max_size=4)),
    "torn": st.tuples(st.just("torn"), records, st.floats(0, 1)),
    "junk": st.tuples(st.just("junk"), junk),
    "duplicate": st.tuples(st.just("duplicate"), st.integers(0, 1000)),
    "truncate": st.tuples(st.just("truncate"), st.floats(0, 1)),
    "read": st.tuples(st.just("read")),
}
# appends are most of a real store's life; the rest is what goes wrong around them
steps = st.sampled_from(["append"] * 6 + ["read"] * 2 + sorted(set(STEPS) - {"append", "read"})
                        ).flatmap(STEPS.__getitem__)


def raw_append(path, data, *, new_line):
    """Write ``data`` past the store's back; ``new_line``: start a line of its own."""
    with open(path, "ab") as f:
        if new_line and f.tell() and path.read_bytes()[-1:] != b"\n":
            f.write(b"\n")
        f.write(data)


@pytest.fixture(scope="module")
def no_fsync():
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(os, "fsync", lambda fd: None)
        yield


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(ops=st.lists(steps, min_size=8, max_size=40))
def test_no_record_lost_or_doubled_and_reading_never_raises(no_fsync, ops):
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        path = root / "results.jsonl"
        store, reader = JsonlStore(root), JsonlStore(root)
        entries = []                                     # (end offset, record) of complete lines
        fresh = iter(range(10**6))

        def check():
            want = expected(entries)
            assert read_results(root) == want
            assert list(reader.records().values()) == want

        for op in ops:
            kind = op[0]
            if kind == "append":
                store.append(op[1])
                entries.append((path.stat().st_size - 1, op[1]))
            elif kind == "concurrent":                   # distinct ids: any order is right
                batch = [dict(r, id=f"t{next(fresh)}") for r in op[1]]
                barrier = threading.Barrier(len(batch))

                def write(record):
                    barrier.wait()
                    JsonlStore(root).append(record)

                threads = [threading.Thread(target=write, args=(r,)) for r in batch]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                data = path.read_bytes()
                for r in batch:
                    line = encode(r)
                    assert data.count(line) == 1         # written whole, once, not interleaved
                    entries.append((data.index(line) + len(line), r))
            elif kind == "torn":     # a writer killed mid-write: a prefix of what append writes
                data = encode(op[1])                     # (the newline first if the tail is torn)
                if path.exists() and path.stat().st_size and path.read_bytes()[-1:] != b"\n":
                    data = b"\n" + data
                raw_append(path, data[:int(op[2] * (len(data) - 1))], new_line=False)
            elif kind == "junk":
                raw_append(path, op[1] + b"\n", new_line=True)
            elif kind == "duplicate" and entries:
                _, record = entries[op[1] % len(entries)]
                raw_append(path, encode(record) + b"\n", new_line=True)
                entries.append((path.stat().st_size - 1, record))
            elif kind == "truncate" and path.exists():
                cut = int(op[1] * path.stat().st_size)
                os.truncate(path, cut)
                entries = [(end, r) for end, r in entries if end <= cut]
                check()                                  # the long-lived reader sees the cut
            elif kind == "read":
                check()
        check()
