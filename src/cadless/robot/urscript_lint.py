"""A small URScript linter for the programs cadless writes (no URScript checker runs here).

It checks what a controller would reject or an integrator would refuse:

* balanced blocks (``def``/``if``/``while``/``thread`` ... ``end``; ``elif``/``else`` inside ``if``);
* every called function is a known URScript function or defined in the file, with a
  valid number of arguments and known keyword names;
* ``force_mode``: a 6-element 0/1 selection vector, type 1..3, a wrench whose force on the
  compliant axes stays within ``max_force_n`` and is 0 elsewhere, 6 positive limits with
  the compliant-axis speed within ``max_approach_speed_m_s`` and deviations within
  ``max_deviation_m``; damping in 0..1 and gain scaling in 0..2, both set before the
  first ``force_mode``; ``zero_ftsensor`` before the first ``force_mode``; every
  ``force_mode`` closed by ``end_force_mode``; no ``movej``/``movel`` while in force mode;
* ``movep``/``movel`` speeds within ``max_speed_m_s`` in force mode and within
  ``max_travel_speed_m_s`` in free motion; accelerations ``a=`` within ``max_accel_m_s2``;
  blend radii >= 0 and smaller than half of each neighbouring ``movep`` segment; poses
  ``p[...]`` with 6 finite numbers.

:func:`lint_program` lints against a :class:`~cadless.robot.safety.SafetyLimits`; the
exporter runs it on every program before it is written (a lint error is a refusal).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

#: Known functions: name -> (min positional+keyword args, max args, keyword names).
KNOWN: dict[str, tuple[int, int, tuple[str, ...]]] = {
    "set_tcp": (1, 1, ("pose",)),
    "set_payload": (1, 3, ("m", "cog", "inertia")),
    "force_mode": (5, 5, ()),
    "force_mode_set_damping": (1, 1, ("damping",)),
    "force_mode_set_gain_scaling": (1, 1, ("scaling",)),
    "end_force_mode": (0, 0, ()),
    "zero_ftsensor": (0, 0, ()),
    "tool_contact": (1, 1, ("direction",)),
    "movel": (1, 5, ("pose", "a", "v", "t", "r")),
    "movej": (1, 5, ("q", "a", "v", "t", "r")),
    "movep": (1, 4, ("pose", "a", "v", "r")),
    "speedl": (2, 4, ("xd", "a", "t", "aRot")),
    "stopl": (1, 2, ("a", "aRot")),
    "sleep": (1, 1, ("t",)),
    "textmsg": (1, 2, ("s1", "s2")),
    "popup": (1, 5, ("s", "title", "warning", "error", "blocking")),
    "get_forward_kin": (0, 2, ("q", "tcp")),
    "get_inverse_kin": (1, 7, ("x", "qnear", "maxPositionError", "maxOrientationError", "tcp")),
    "get_actual_joint_positions_history": (0, 1, ("steps",)),
    "get_actual_tcp_pose": (0, 0, ()),
    "get_actual_joint_positions": (0, 0, ()),
    "pose_trans": (2, 2, ()),
    "sync": (0, 0, ()),
}
_KEYWORDS = {"if", "elif", "while", "def", "thread", "return", "not", "and", "or", "local", "global",
             "halt", "end", "else", "True", "False", "p"}
_CALL = re.compile(r"\b([A-Za-z_][A-Za-z0-9_]*)\s*\(")
_NUM = re.compile(r"^-?\d+(\.\d+)?(e-?\d+)?$")


@dataclass(frozen=True)
class LintIssue:
    line: int
    message: str

    def __str__(self) -> str:
        return f"line {self.line}: {self.message}"


def _split_args(s: str) -> list[str]:
    args, depth, cur, in_str = [], 0, "", False
    for ch in s:
        if ch == '"':
            in_str = not in_str
        if not in_str and ch in "([":
            depth += 1
        elif not in_str and ch in ")]":
            depth -= 1
        if ch == "," and depth == 0 and not in_str:
            args.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        args.append(cur.strip())
    return args


def _call_args(line: str, start: int) -> str | None:
    depth, in_str = 0, False
    for i in range(start, len(line)):
        ch = line[i]
        if ch == '"':
            in_str = not in_str
        elif not in_str and ch == "(":
            depth += 1
        elif not in_str and ch == ")":
            depth -= 1
            if depth == 0:
                return line[start + 1:i]
    return None


def _numbers(s: str) -> list[float] | None:
    s = s.strip()
    if s.startswith("p["):
        s = s[1:]
    if not (s.startswith("[") and s.endswith("]")):
        return None
    parts = [x.strip() for x in s[1:-1].split(",")]
    if not all(_NUM.match(x) for x in parts):
        return None
    return [float(x) for x in parts]


def lint_program(text: str, limits: Any) -> list[LintIssue]:
    """:func:`lint_urscript` against a :class:`~cadless.robot.safety.SafetyLimits`."""
    return lint_urscript(text, limits.max_force_n, limits.max_speed_m_s, limits.max_approach_speed_m_s,
                         limits.max_deviation_m, limits.max_travel_speed_m_s, limits.max_accel_m_s2)


def lint_urscript(text: str, max_force_n: float = 30.0, max_speed_m_s: float = 0.1,
                  max_approach_speed_m_s: float = 0.01, max_deviation_m: float = 0.1,
                  max_travel_speed_m_s: float = 0.25, max_accel_m_s2: float = 1.2) -> list[LintIssue]:
    """Problems found in a URScript program (empty list: clean). See the module docstring."""
    issues: list[LintIssue] = []
    speeds = (max_speed_m_s, max_travel_speed_m_s, max_accel_m_s2)
    lines = text.splitlines()
    stack: list[tuple[str, int]] = []
    defined = {m.group(1): len(_split_args(m.group(2))) for m in
               re.finditer(r"^\s*def\s+([A-Za-z_]\w*)\s*\((.*?)\)\s*:", text, re.M)}
    state = {"damping": False, "gain": False, "zeroed": False, "force": False}
    moves: list[tuple[int, list[float], float]] = []  # consecutive movep: (line, xyz, r)

    def flush_moves() -> None:
        issues.extend(_blend_issues(moves))
        moves.clear()

    for ln, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].rstrip() if '"' not in raw else raw.rstrip()
        code = line.strip()
        if not code:
            continue
        issues.extend(_block_issues(code, ln, stack))
        for m in _CALL.finditer(code):
            name = m.group(1)
            if name in _KEYWORDS or (code.startswith("def ") and m.start() == code.index(name)):
                continue
            body = _call_args(code, m.end() - 1)
            if body is None:
                issues.append(LintIssue(ln, f"unbalanced parentheses in call to {name}"))
                continue
            args = _split_args(body)
            if name in defined:
                if len(args) != defined[name]:
                    issues.append(LintIssue(ln, f"{name} takes {defined[name]} arguments, got {len(args)}"))
                continue
            if name not in KNOWN:
                issues.append(LintIssue(ln, f"unknown function {name}"))
                continue
            lo, hi, kws = KNOWN[name]
            if not lo <= len(args) <= hi:
                issues.append(LintIssue(ln, f"{name} takes {lo}..{hi} arguments, got {len(args)}"))
            pos, kw, names = _positional_and_keywords(args)
            issues.extend(LintIssue(ln, f"{name}: unknown keyword argument {k}") for k in names if k not in kws)
            issues.extend(LintIssue(ln, msg) for msg in _check_call(
                name, pos, kw, state, max_force_n, speeds, max_approach_speed_m_s, max_deviation_m))
            if name == "movep":
                xyz = _numbers(pos[0]) if pos else None
                r = float(kw.get("r", "0")) if _NUM.match(kw.get("r", "0")) else 0.0
                if xyz is not None:
                    moves.append((ln, xyz[:3], r))
            elif name in ("movel", "movej", "end_force_mode", "force_mode"):
                if name != "force_mode":
                    flush_moves()
    flush_moves()
    for head, ln in stack:
        issues.append(LintIssue(ln, f"'{head}' block opened here is never closed with 'end'"))
    if state["force"]:
        issues.append(LintIssue(len(lines), "force_mode still active at the end (missing end_force_mode)"))
    return issues


def _block_issues(code: str, ln: int, stack: list[tuple[str, int]]) -> list[LintIssue]:
    """Block structure of line ``ln``: opens (``def``, ``thread``, ``if``, ``while``) pushed
    on ``stack``, ``end`` pops; what is wrong with it."""
    head = code.split()[0].rstrip(":").split("(")[0]
    if head in ("def", "thread", "if", "while"):
        stack.append((head, ln))
        return [] if code.endswith(":") else [LintIssue(ln, f"'{head}' line must end with ':'")]
    if head in ("elif", "else"):
        return [] if stack and stack[-1][0] == "if" else [LintIssue(ln, f"'{head}' outside an if block")]
    if code == "end":
        if not stack:
            return [LintIssue(ln, "'end' without an open block")]
        stack.pop()
    return []


def _positional_and_keywords(args: list[str]) -> tuple[list[str], dict[str, str], list[str]]:
    """A call's arguments split into positional ones and ``name=value`` keywords (the last
    value of each), with the keyword names in order as written."""
    kw, names = {}, []
    for a in args:
        mk = re.match(r"^([A-Za-z_]\w*)\s*=(?!=)\s*(.*)$", a)
        if mk:
            kw[mk.group(1)] = mk.group(2)
            names.append(mk.group(1))
    return [a for a in args if not re.match(r"^[A-Za-z_]\w*\s*=(?!=)", a)], kw, names


def _blend_issues(moves: list[tuple[int, list[float], float]]) -> list[LintIssue]:
    """Consecutive ``movep`` (line, xyz, blend radius) whose radius is not below half a neighbouring segment."""
    issues = []
    for k, (ln, xyz, r) in enumerate(moves):
        for j in (k - 1, k + 1):
            if 0 <= j < len(moves):
                d = math.dist(xyz, moves[j][1])
                if r >= d / 2:
                    issues.append(LintIssue(ln, f"blend radius {r:g} m not below half the segment ({d / 2:g} m)"))
    return issues


def _check_call(name: str, pos: list[str], kw: dict[str, str], state: dict[str, bool], max_force_n: float,
                speeds: tuple[float, float, float], max_approach_m_s: float, max_dev_m: float) -> list[str]:
    max_speed_m_s, max_travel_m_s, max_accel = speeds
    out = []
    if name in ("movel", "movep", "movej", "set_tcp") and pos:
        nums = _numbers(pos[0])
        if pos[0].startswith("p[") and (nums is None or len(nums) != 6):
            out.append(f"{name}: pose must be p[x, y, z, rx, ry, rz] with 6 numbers")
    if name in ("movel", "movep"):
        v = kw.get("v")
        if v is not None and _NUM.match(v):
            limit = max_speed_m_s if state["force"] else max_travel_m_s
            if not 0 < float(v) <= limit * (1 + 1e-9):
                what = "contact" if state["force"] else "free-motion"
                out.append(f"{name}: {what} speed v={v} outside (0, {limit:g}] m/s")
        a = kw.get("a")
        if a is not None and _NUM.match(a) and not 0 < float(a) <= max_accel * (1 + 1e-9):
            out.append(f"{name}: acceleration a={a} outside (0, {max_accel:g}] m/s^2")
        r = kw.get("r")
        if r is not None and _NUM.match(r) and float(r) < 0:
            out.append(f"{name}: negative blend radius {r}")
        if name == "movel" and state["force"]:
            out.append("movel while in force mode (use movep, or end_force_mode first)")
    if name == "movej" and state["force"]:
        out.append("movej while in force mode")
    if name == "force_mode_set_damping":
        d = float(pos[0]) if pos and _NUM.match(pos[0]) else None
        if d is None or not 0 <= d <= 1:
            out.append(f"force_mode_set_damping: expected a number in 0..1, got {pos[0] if pos else None}")
        state["damping"] = True
    if name == "force_mode_set_gain_scaling":
        g = float(pos[0]) if pos and _NUM.match(pos[0]) else None
        if g is None or not 0 <= g <= 2:
            out.append(f"force_mode_set_gain_scaling: expected a number in 0..2, got {pos[0] if pos else None}")
        state["gain"] = True
    if name == "zero_ftsensor":
        if state["force"]:
            out.append("zero_ftsensor while in force mode (the tool must be unloaded)")
        state["zeroed"] = True
    if name == "end_force_mode":
        if not state["force"]:
            out.append("end_force_mode without force_mode")
        state["force"] = False
    if name == "force_mode":
        if not (state["damping"] and state["gain"]):
            out.append("force_mode before force_mode_set_damping and force_mode_set_gain_scaling")
        if not state["zeroed"]:
            out.append("force_mode before zero_ftsensor")
        state["force"] = True
        if len(pos) != 5:
            return out
        sel, wrench, typ, lim = _numbers(pos[1]), _numbers(pos[2]), pos[3], _numbers(pos[4])
        if sel is None or len(sel) != 6 or any(s not in (0.0, 1.0) for s in sel):
            out.append(f"force_mode: selection vector must be 6 values of 0 or 1, got {pos[1]}")
            return out
        if typ not in ("1", "2", "3"):
            out.append(f"force_mode: type must be 1, 2 or 3, got {typ}")
        if wrench is None or len(wrench) != 6:
            out.append(f"force_mode: wrench must be 6 numbers, got {pos[2]}")
        else:
            for i in range(6):
                if sel[i] == 0 and wrench[i] != 0:
                    out.append(f"force_mode: wrench[{i}] = {wrench[i]:g} on a non-compliant axis")
                if sel[i] == 1 and i < 3 and abs(wrench[i]) > max_force_n:
                    out.append(f"force_mode: force {wrench[i]:g} N above the limit {max_force_n:g} N")
        if lim is None or len(lim) != 6 or any(x <= 0 for x in lim):
            out.append(f"force_mode: limits must be 6 positive numbers, got {pos[4]}")
        else:
            for i in range(3):
                if sel[i] == 1 and lim[i] > max_approach_m_s:
                    out.append(f"force_mode: speed limit {lim[i]:g} m/s on compliant axis {i} above "
                               f"{max_approach_m_s:g} m/s")
                if sel[i] == 0 and lim[i] > max_dev_m:
                    out.append(f"force_mode: deviation limit {lim[i]:g} m on axis {i} above {max_dev_m:g} m")
    return out
