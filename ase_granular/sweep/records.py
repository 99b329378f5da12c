"""A store's records: one line of strict JSON each, what counts as one when read back,
and which one of a task's records is kept (the stores' shared rules)."""
import json


def _parse_record(line):
    """The record in one line (bytes, or str), or None if it is not a record."""
    try:
        value = json.loads(line.decode("utf-8") if isinstance(line, bytes) else line)
    except (UnicodeDecodeError, ValueError, RecursionError, TypeError):
        return None
    return value if _is_record(value) else None


def _is_record(value):
    return (isinstance(value, dict) and isinstance(value.get("id"), str) and value["id"] != ""
            and isinstance(value.get("status"), str))


def _encode_record(record):
    """One line of strict JSON (no NaN or Infinity tokens), newline-terminated."""
    if not _is_record(record):
        raise ValueError(f"not a record (a dict with a string id and status): {record!r:.200}")
    return (json.dumps(record, allow_nan=False) + "\n").encode("ascii")


def _merge_record(records, record):
    """Merge ``record`` into ``records`` (a dict id -> record, in order of first appearance);
    True if it is now the one kept for its id.

    One record per task id: an "ok" record is kept over a later record that is
    not ok, and otherwise the last one written wins.  Why: a sweep re-runs a
    task only when its record is not ok (``retry_failed``, or a timeout), so a
    later ok record supersedes an earlier failure, and a later record of the
    same kind is a deliberate re-run; a failure written after a result can only
    come from a duplicated line or a race, and must not hide the computed result.
    """
    old = records.get(record["id"])
    if old is None or record["status"] == "ok" or old["status"] != "ok":
        records[record["id"]] = record
        return True
    return False


def _packing_of(records, task_id):
    """The record of ``task_id`` if it is ok; else a KeyError or ValueError saying why
    there is no packing."""
    record = records.get(task_id)
    if record is None:
        raise KeyError(f"no record of task {task_id!r} in this store")
    if record["status"] != "ok":
        raise ValueError(f"task {task_id!r} has no packing: its record is {record['status']!r} "
                         f"({record.get('error', '')})")
    return record
