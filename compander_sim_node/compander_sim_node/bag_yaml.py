"""A small YAML emitter and a parser for the YAML subset that rosbag2's ``metadata.yaml`` uses (with a
fallback to a full YAML parser, ruamel.yaml, for anything outside the subset)."""

from __future__ import annotations

import json
import math
import re
from typing import Any

from .bag_errors import BagError

_PLAIN_SAFE = re.compile(r"^[A-Za-z_/][A-Za-z0-9_./\-]*$")
_RESERVED = {"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"}


def _scalar(v: Any) -> str:
    if v is None:
        return "~"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return ".nan"
        if math.isinf(v):
            return ".inf" if v > 0 else "-.inf"
        return repr(v)
    s = str(v)
    if _PLAIN_SAFE.match(s) and s.lower() not in _RESERVED:
        return s
    return json.dumps(s, ensure_ascii=True)  # a JSON string is a valid YAML double-quoted scalar


def emit_yaml(obj: Any, indent: int = 0) -> str:
    """Block-style YAML for dicts / lists / scalars (the layout yaml-cpp gives metadata.yaml)."""
    return "".join(_emit(obj, indent)) or "{}\n"


def _emit(obj: Any, ind: int) -> list[str]:
    pad = " " * ind
    out: list[str] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            key = _scalar(str(k))
            if isinstance(v, dict) and v:
                out.append(f"{pad}{key}:\n")
                out.extend(_emit(v, ind + 2))
            elif isinstance(v, list) and v:
                out.append(f"{pad}{key}:\n")
                out.extend(_emit(v, ind + 2))
            elif isinstance(v, dict | list):
                out.append(f"{pad}{key}: {'{}' if isinstance(v, dict) else '[]'}\n")
            else:
                out.append(f"{pad}{key}: {_scalar(v)}\n")
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, dict | list) and v:
                sub = _emit(v, ind + 2)
                out.append(f"{pad}- {sub[0][ind + 2 :]}")
                out.extend(sub[1:])
            elif isinstance(v, dict | list):
                out.append(f"{pad}- {'{}' if isinstance(v, dict) else '[]'}\n")
            else:
                out.append(f"{pad}- {_scalar(v)}\n")
    else:
        out.append(f"{pad}{_scalar(obj)}\n")
    return out


class YamlSubsetError(ValueError):
    pass


def _strip_comment(s: str) -> str:
    quote = None
    i = 0
    while i < len(s):
        c = s[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 1  # skip the escaped character
            elif c == quote:
                quote = None
        elif c in "\"'" and (i == 0 or s[i - 1] in " :-[{,"):
            quote = c
        elif c == "#" and (i == 0 or s[i - 1] in " \t"):
            return s[:i].rstrip()
        i += 1
    return s.rstrip()


def _parse_scalar(s: str) -> Any:
    s = s.strip()
    if not s:
        return None
    if s[0] == '"':
        try:
            return json.loads(s)
        except ValueError:
            raise YamlSubsetError(f"bad double-quoted scalar {s!r}") from None
    if s[0] == "'":
        if len(s) < 2 or s[-1] != "'":
            raise YamlSubsetError(f"bad single-quoted scalar {s!r}")
        return s[1:-1].replace("''", "'")
    if s in ("{}", "[]"):
        return {} if s == "{}" else []
    if s[0] == "[" and s[-1] == "]" and not re.search(r"[\[\]{}\"']", s[1:-1]):
        return [_parse_scalar(x) for x in s[1:-1].split(",") if x.strip()]
    if s[0] == "{" and s[-1] == "}" and not re.search(r"[\[\]{}\"']", s[1:-1]):
        items = [x.split(":", 1) for x in s[1:-1].split(",") if x.strip()]
        if all(len(kv) == 2 for kv in items):
            return {k.strip(): _parse_scalar(v) for k, v in items}
    if s[0] in "{|>&*!%@`":
        raise YamlSubsetError(f"unsupported YAML construct {s!r}")
    low = s.lower()
    if low in ("~", "null"):
        return None
    if low in ("true", "false"):
        return low == "true"
    if re.fullmatch(r"[-+]?\d+", s):
        return int(s)
    if re.fullmatch(r"[-+]?(\d+\.\d*|\.\d+|\d+)([eE][-+]?\d+)?", s):
        return float(s)
    return s


def _split_key(content: str) -> tuple[str, str] | None:
    if content[0] in "\"'":
        q = content[0]
        end = content.find(q, 1)
        while q == '"' and end > 0 and content[end - 1] == "\\":
            end = content.find(q, end + 1)
        if end < 0 or not content[end + 1 :].startswith(":"):
            return None
        return str(_parse_scalar(content[: end + 1])), content[end + 2 :]
    m = re.match(r"^([^:#]+?):(?:\s+(.*))?$", content)
    if not m:
        return None
    return m.group(1).strip(), (m.group(2) or "")


def parse_yaml(text: str) -> Any:
    """Parse the block-style YAML subset of rosbag2 metadata (maps, sequences, scalars, empty flow
    collections). Raises YamlSubsetError on anything else."""
    lines: list[list[Any]] = []
    for raw in text.splitlines():
        if raw.strip() in ("---", "...") or not raw.strip():
            continue
        if "\t" in raw[: len(raw) - len(raw.lstrip())]:
            raise YamlSubsetError("tab indentation")
        body = _strip_comment(raw)
        if not body.strip():
            continue
        lines.append([len(body) - len(body.lstrip(" ")), body.strip()])
    if not lines:
        return None
    value, i = _parse_block(lines, 0, lines[0][0])
    if i != len(lines):
        raise YamlSubsetError(f"unexpected content: {lines[i][1]!r}")
    return value


def _parse_block(lines: list[list[Any]], i: int, ind: int) -> tuple[Any, int]:
    if lines[i][1] == "-" or lines[i][1].startswith("- "):
        seq: list[Any] = []
        while i < len(lines) and lines[i][0] == ind and (lines[i][1] == "-" or lines[i][1].startswith("- ")):
            rest = lines[i][1][1:].lstrip()
            if not rest:
                if i + 1 < len(lines) and lines[i + 1][0] > ind:
                    v, i = _parse_block(lines, i + 1, lines[i + 1][0])
                else:
                    v, i = None, i + 1
                seq.append(v)
                continue
            sub_ind = ind + len(lines[i][1]) - len(rest)
            if _split_key(rest) is not None and not rest.startswith(("[", '"', "'")) or rest.startswith("- "):
                lines[i] = [sub_ind, rest]
                v, i = _parse_block(lines, i, sub_ind)
            else:
                v, i = _parse_scalar(rest), i + 1
            seq.append(v)
        return seq, i
    mapping: dict[str, Any] = {}
    while i < len(lines) and lines[i][0] == ind and not (lines[i][1] == "-" or lines[i][1].startswith("- ")):
        kv = _split_key(lines[i][1])
        if kv is None:
            if not mapping and (i + 1 == len(lines) or lines[i + 1][0] < ind):
                return _parse_scalar(lines[i][1]), i + 1
            raise YamlSubsetError(f"expected 'key: value', got {lines[i][1]!r}")
        key, rest = kv
        i += 1
        if rest.strip():
            mapping[key] = _parse_scalar(rest)
        elif i < len(lines) and (
            lines[i][0] > ind or (lines[i][0] == ind and (lines[i][1] == "-" or lines[i][1].startswith("- ")))
        ):
            mapping[key], i = _parse_block(lines, i, lines[i][0])
        else:
            mapping[key] = None
    return mapping, i


def load_yaml(text: str) -> Any:
    """Own subset parser first; a full YAML parser (ruamel.yaml, which rosbags brings) if that fails."""
    try:
        return parse_yaml(text)
    except YamlSubsetError as err:
        try:
            from ruamel.yaml import YAML
        except ImportError:
            raise BagError(f"cannot parse YAML ({err}) and ruamel.yaml is not installed") from None
        try:
            return YAML(typ="safe").load(text)
        except Exception as exc:  # noqa: BLE001 - any parser failure is a bad file
            raise BagError(f"invalid YAML: {str(exc).splitlines()[0]}") from None
