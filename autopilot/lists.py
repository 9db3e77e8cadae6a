"""The lists the autopilot owns (the mission, the geofence, the rally points): their items as the
bridge's records (topics.LISTS, so that every download, also from a restarted bridge, gives what was
uploaded field for field), and their file, which keeps them across restarts, as PX4's dataman does.

The file is JSON: ``{"version": 1, "lists": {"mission": {"id": N, "items": [...]}, ...}}``, each item
its MissionItem fields and ``raw`` (the ground station's MAVLink fields). It is written atomically
after every accepted change. A file that cannot be read or checked is refused whole, with the reason
and its path, and left as it is: the vehicle starts with empty lists (its next change overwrites it).
A restored list goes through the same checks as an upload (autopilot/core.py command): the fence
against home, a mission against the fence in force.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import cast

import numpy as np

from autopilot.mission import MissionItem, MissionStore
from tricopter_common.messages import Command, ListKind, MissionAction, Result
from tricopter_common.storage import write_json_atomic

VERSION = 1
NAMES = {ListKind.MISSION: "mission", ListKind.FENCE: "fence", ListKind.RALLY: "rally"}
COMMIT = {ListKind.MISSION: Command.MISSION_SET, ListKind.FENCE: Command.FENCE_SET,
          ListKind.RALLY: Command.RALLY_SET}
KIND_OF_COMMIT = {c: k for k, c in COMMIT.items()}
# a restart restores the mission before the fence: a fence uploaded after a mission it excludes was
# accepted (PX4 refuses the mission's start, not the fence), and must be again
RESTORE_ORDER = (ListKind.MISSION, ListKind.FENCE, ListKind.RALLY)


class ListFileError(ValueError):
    """A lists file that cannot be used; the message names the file and the problem."""


def lists_of(store: MissionStore) -> dict[ListKind, tuple[int, list[MissionItem]]]:
    """The lists in force: kind -> (list id, items)."""
    return {ListKind.MISSION: (store.mission_id, list(store.items)),
            ListKind.FENCE: (store.fence_id, list(store.fence_items)),
            ListKind.RALLY: (store.rally_id, list(store.rally_items))}


def records(kind: ListKind, list_id: int, items: list[MissionItem]) -> list[dict]:
    """A list as MISSION_ITEM payloads: one per item (an empty list: one record of count 0)."""
    if not items:
        return [{"list_kind": int(kind), "mission_id": list_id, "seq": 0, "count": 0}]
    out = []
    for seq, it in enumerate(items):
        rec = {"list_kind": int(kind), "mission_id": list_id, "seq": seq, "count": len(items),
               "action": int(it.action), "autocontinue": int(it.autocontinue), "x_w": np.array(it.x_w),
               "yaw_rad": it.yaw_rad, "hold_s": it.hold_s, "accept_m": it.accept_m, "speed_m_s": it.speed_m_s,
               "vertices": it.vertices, "group": it.group, "radius_m": it.radius_m}
        if it.raw:
            frame, cmd, auto, params, x, y, z = it.raw
            rec.update(mav_frame=frame, mav_cmd=cmd, mav_autocontinue=auto, mav_params=np.array(params),
                       mav_x=x, mav_y=y, mav_z=z)
        out.append(rec)
    return out


# --- the file ----------------------------------------------------------------------------------------

def _num(v: float) -> float | None:
    return None if math.isnan(v) else v  # JSON has no NaN


def _item_json(it: MissionItem) -> dict:
    d = {"action": int(it.action), "x_w": [_num(v) for v in it.x_w], "yaw_rad": _num(it.yaw_rad),
         "hold_s": _num(it.hold_s), "accept_m": _num(it.accept_m), "speed_m_s": _num(it.speed_m_s),
         "autocontinue": bool(it.autocontinue), "vertices": it.vertices, "group": it.group,
         "radius_m": _num(it.radius_m)}
    if it.raw:
        frame, cmd, auto, params, x, y, z = it.raw
        d["raw"] = {"frame": frame, "command": cmd, "autocontinue": auto, "params": [_num(v) for v in params],
                    "x": x, "y": y, "z": _num(z)}
    return d


def _f(v: object) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"{v!r} is not a number")
    return float(v)


def _int(v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{v!r} is not an integer")
    return v


def _item_of(d: object) -> MissionItem:
    if not isinstance(d, dict):
        raise ValueError(f"an item must be an object, got {type(d).__name__}")
    raw = ()
    if "raw" in d:
        r = d["raw"]
        if not isinstance(r, dict) or not isinstance(r.get("params"), list) or len(r["params"]) != 4:
            raise ValueError("raw: expected frame, command, autocontinue, 4 params, x, y, z")
        raw = (_int(r["frame"]), _int(r["command"]), _int(r["autocontinue"]), tuple(_f(v) for v in r["params"]),
               _int(r["x"]), _int(r["y"]), _f(r["z"]))
    x_w = d.get("x_w")
    if not isinstance(x_w, list) or len(x_w) != 3:
        raise ValueError("x_w: expected 3 numbers")
    it = MissionItem(action=MissionAction(_int(d["action"])),
                     x_w=cast(tuple[float, float, float], tuple(_f(v) for v in x_w)),  # 3, checked above
                     yaw_rad=_f(d["yaw_rad"]), hold_s=_f(d["hold_s"]), accept_m=_f(d["accept_m"]),
                     speed_m_s=_f(d["speed_m_s"]), autocontinue=bool(d["autocontinue"]),
                     vertices=_int(d["vertices"]), group=_int(d["group"]), radius_m=_f(d["radius_m"]), raw=raw)
    why = it.check()
    if why:
        raise ValueError(why)
    return it


class ListFile:
    """One vehicle's lists file (None: nothing kept)."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path else None

    def load(self) -> dict[ListKind, tuple[int, list[MissionItem]]]:
        """The lists in the file ({} if there is none); ListFileError if it cannot be used."""
        if self.path is None:
            return {}
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError) as exc:
            raise ListFileError(f"lists file {self.path}: unreadable ({exc})") from exc
        try:
            data = json.loads(text)
            if not isinstance(data, dict) or data.get("version") != VERSION or not isinstance(data.get("lists"), dict):
                raise ValueError(f"expected {{'version': {VERSION}, 'lists': {{...}}}}")
            out = {}
            for kind, name in NAMES.items():
                entry = data["lists"].get(name)
                if entry is None:
                    continue
                if not isinstance(entry, dict) or not isinstance(entry.get("items"), list):
                    raise ValueError(f"{name}: expected an id and items")
                lid = _int(entry.get("id"))
                if not 0 <= lid <= 0xFFFFFFFF:
                    raise ValueError(f"{name}: id {lid} outside 0..2^32-1")
                items = []
                for i, d in enumerate(entry["items"]):
                    try:
                        items.append(_item_of(d))
                    except (KeyError, ValueError, TypeError) as exc:
                        raise ValueError(f"{name} item {i}: {exc}") from None
                out[kind] = (lid, items)
            return out
        except (ValueError, KeyError, TypeError, RecursionError) as exc:
            raise ListFileError(f"lists file {self.path}: {exc} (nothing loaded; the file is left as it is)") from exc

    def save(self, lists: dict[ListKind, tuple[int, list[MissionItem]]]) -> None:
        """Write the lists (atomically: a crash leaves the old file or the new one). OSError on failure."""
        if self.path is None:
            return
        doc = {"version": VERSION, "lists": {NAMES[k]: {"id": lid, "items": [_item_json(it) for it in items]}
                                             for k, (lid, items) in lists.items()}}
        write_json_atomic(self.path, doc)


def restore(store: MissionStore, lists: dict[ListKind, tuple[int, list[MissionItem]]],
            command: Callable[[int, tuple[float, ...]], tuple[Result, str]]) -> list[str]:
    """Stage and commit each saved list through ``command`` (the autopilot's, with its checks): what
    was refused, one line per list ([] when all came back)."""
    problems = []
    for kind in RESTORE_ORDER:
        if kind not in lists:
            continue
        lid, items = lists[kind]
        for seq, it in enumerate(items):
            store.stage(lid, seq, len(items), it)
        r, why = command(int(COMMIT[kind]), (float(lid), float(len(items))) + (math.nan,) * 5)
        if r != Result.ACCEPTED:
            problems.append(f"the saved {NAMES[kind]} ({len(items)} items) was refused: {why}")
    return problems
