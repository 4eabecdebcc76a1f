"""rosbag2 (Jazzy, metadata version 9) helpers shared by the recorder, replay and the reindex command.

- message definitions (``ros2msg`` full text with nested types, as rosbag2_storage_mcap builds it) and
  type description hashes (RIHS01) from the installed ``share/<pkg>/msg`` files;
- building, writing and reading ``metadata.yaml``;
- scanning an ``.mcap`` file, and rebuilding a file that lost its summary (SIGKILL) plus its ``metadata.yaml``.

The QoS profile dicts are in ``bag_qos``, the YAML emitter / subset parser in ``bag_yaml``, the exact CDR
message size in ``bag_cdr`` and ``BagError`` in ``bag_errors``.

Command line::

    python -m compander_sim_node.bag_tools reindex BAG [--keep-original]
    python -m compander_sim_node.bag_tools info BAG
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .bag_errors import BagError
from .bag_qos import parse_qos_profiles, qos_to_dict
from .bag_yaml import emit_yaml, load_yaml

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"
CUSTOM_DATA_RECORD = "rosbag2_custom_data"  # MCAP metadata record: metadata.yaml's custom_data, at start
STORAGE_ID = "mcap"
DEFINITION_SEPARATOR = "=" * 80 + "\n"
PRIMITIVE_TYPES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string wstring".split()
)
_TYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$")


# ------------------------------------------------------------------------------------- zstd support


def ensure_zstd() -> bool:
    """True if mcap can read and write zstd chunks (its ``zstandard`` dependency imports)."""
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------------ message definitions, hashes


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', Type); BagError if malformed."""
    m = _TYPE_RE.match(type_name or "")
    if not m:
        raise BagError(f"malformed type name {type_name!r} (expected 'package/msg/Type')")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type_name(type_name: str) -> str:
    pkg, ns, name = split_type_name(type_name)
    return f"{pkg}/{ns}/{name}"


def interface_file(type_name: str, ext: str) -> Path:
    """share/<pkg>/<ns>/<Type>.<ext> of an installed interface package (ament index)."""
    pkg, ns, name = split_type_name(type_name)
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        share = Path(get_package_share_directory(pkg))
    except (PackageNotFoundError, LookupError, ValueError):
        raise BagError(f"interface package {pkg!r} not found in AMENT_PREFIX_PATH") from None
    path = share / ns / f"{name}.{ext}"
    if not path.is_file():
        raise BagError(f"{path} not found (type {type_name})")
    return path


def _msg_dependencies(text: str, package: str) -> set[str]:
    deps: set[str] = set()
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        token = line.split()[0]
        token = re.sub(r"\[[^\]]*\]$", "", token)
        token = re.split(r"<=", token, maxsplit=1)[0]
        if token in PRIMITIVE_TYPES or "=" in token:
            continue
        deps.add(token if "/" in token else f"{package}/{token}")
    return deps


def message_definition(type_name: str) -> str:
    """Full ros2msg text: the type's .msg, then each nested type once (depth first, sorted), each after
    ``'=' * 80 + '\\nMSG: pkg/Type\\n'`` - the concatenation rosbag2_storage_mcap writes as schema data."""
    seen: set[str] = set()

    def text_of(name: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {type_name} nests too deep")
        pkg = split_type_name(name)[0]
        text = interface_file(name, "msg").read_text()
        out = text
        for dep in sorted(_msg_dependencies(text, pkg)):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DEFINITION_SEPARATOR + f"MSG: {dep}\n" + text_of(dep, depth + 1)
        return out

    return text_of(type_name, 0)


def rihs01_from_description(type_description_msg: dict[str, Any]) -> str:
    """REP-2011 type hash from a ``type_description_msg`` dict (the generated share/<pkg>/msg/<T>.json)."""
    d = copy.deepcopy(type_description_msg)
    for td in [d["type_description"], *d["referenced_type_descriptions"]]:
        for f in td["fields"]:
            f.pop("default_value", None)
    d["referenced_type_descriptions"] = sorted(d["referenced_type_descriptions"], key=lambda t: t["type_name"])
    text = json.dumps(d, ensure_ascii=True, allow_nan=False, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


def type_hash(type_name: str) -> str:
    """RIHS01 hash of an installed type: the one rosidl generated into its .json (computed if absent)."""
    full = normalize_type_name(type_name)
    data = json.loads(interface_file(full, "json").read_text())
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry["hash_string"])
    return rihs01_from_description(data["type_description_msg"])


# ------------------------------------------------------------------------------------------ metadata


@dataclass
class TopicInfo:
    name: str
    type: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0
    serialization_format: str = "cdr"


@dataclass
class FileInfo:
    path: str  # relative to the bag directory
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


def build_metadata(
    files: list[FileInfo],
    topics: list[TopicInfo],
    custom_data: dict[str, str] | None = None,
    ros_distro: str = ROS_DISTRO,
) -> dict[str, Any]:
    """The BagMetadata mapping (the content of ``rosbag2_bagfile_information``), keys in rosbag2's order."""
    counted = [f for f in files if f.message_count]
    start = min((f.starting_time_ns for f in counted), default=0)
    end = max((f.starting_time_ns + f.duration_ns for f in counted), default=0)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_ID,
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.message_count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [qos_to_dict(q) for q in t.offered_qos_profiles],
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.starting_time_ns},
                "duration": {"nanoseconds": f.duration_ns},
                "message_count": f.message_count,
            }
            for f in files
        ],
        "custom_data": {str(k): str(v) for k, v in (custom_data or {}).items()},
        "ros_distro": ros_distro,
    }


def write_metadata(bag_dir: str | os.PathLike[str], metadata: dict[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temp file + rename)."""
    path = Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + ".tmp")
    tmp.write_text(emit_yaml({"rosbag2_bagfile_information": metadata}))
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The validated ``rosbag2_bagfile_information`` mapping of a bag directory."""
    path = Path(bag_dir) / METADATA_FILE
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise BagError(f"{bag_dir}: not a rosbag2 bag (no {METADATA_FILE})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{path}: cannot read: {exc}") from None
    try:
        doc = load_yaml(text)
    except BagError as exc:
        raise BagError(f"{path}: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{path}: no rosbag2_bagfile_information mapping")
    meta = doc["rosbag2_bagfile_information"]
    try:
        version = int(meta["version"])
        storage = str(meta["storage_identifier"])
        paths = [str(p) for p in meta["relative_file_paths"] or []]
        topics = meta.get("topics_with_message_count") or []
        for t in topics:
            _ = t["topic_metadata"]["name"], t["topic_metadata"]["type"], int(t["message_count"])
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{path}: invalid metadata ({type(exc).__name__}: {exc})") from None
    if version > METADATA_VERSION or version < 1:
        raise BagError(f"{path}: unsupported rosbag2 metadata version {version}")
    if storage != STORAGE_ID:
        raise BagError(f"{path}: storage {storage!r} is not supported (only mcap)")
    if (meta.get("compression_mode") or "").lower() not in ("", "none"):
        raise BagError(f"{path}: file/message compression {meta.get('compression_mode')!r} is not supported")
    if not paths:
        raise BagError(f"{path}: the bag lists no files")
    return meta


def bag_files(bag_dir: str | os.PathLike[str], meta: dict[str, Any]) -> list[Path]:
    """The bag's storage files, in metadata order, checked to exist."""
    out = []
    for rel in meta["relative_file_paths"]:
        p = Path(bag_dir) / Path(str(rel)).name
        if not p.is_file():
            raise BagError(f"{bag_dir}: file {p.name} listed in {METADATA_FILE} is missing")
        out.append(p)
    return out


# ------------------------------------------------------------------------------------ scanning / reindex


@dataclass
class McapScan:
    """What a linear read of one .mcap found (only complete, CRC-valid chunks count)."""

    path: Path
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    metadata: list[Any] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    complete: bool = False  # footer reached
    problem: str = ""  # why the scan stopped early
    good_chunks: int = 0
    bad_chunks: int = 0  # skipped: CRC or decompression failed


def _iter_records(path: Path, scan: McapScan, emit_chunks: bool = True):
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        try:
            yield from StreamReader(f, emit_chunks=emit_chunks, record_size_limit=1 << 31).records
            scan.complete = True
        except Exception as exc:  # noqa: BLE001 - truncated / corrupt tail: stop at the last good record
            scan.problem = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]


def scan_mcap(path: str | os.PathLike[str], on_message=None) -> McapScan:
    """Read every record of ``path`` in file order, stopping quietly at a truncated or corrupt tail.

    ``on_message(schema, channel, message)`` is called for each message of each good chunk."""
    from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    path = Path(path)
    scan = McapScan(path)

    def take(rec: Any) -> None:
        if isinstance(rec, Schema):
            scan.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            scan.channels[rec.id] = rec
        elif isinstance(rec, Message):
            scan.counts[rec.channel_id] = scan.counts.get(rec.channel_id, 0) + 1
            scan.start_ns = rec.log_time if scan.start_ns is None else min(scan.start_ns, rec.log_time)
            scan.end_ns = rec.log_time if scan.end_ns is None else max(scan.end_ns, rec.log_time)
            if on_message is not None:
                ch = scan.channels.get(rec.channel_id)
                on_message(scan.schemas.get(ch.schema_id) if ch else None, ch, rec)

    in_summary = False
    for rec in _iter_records(path, scan):
        if isinstance(rec, Chunk):
            try:
                inner = breakup_chunk(rec, validate_crc=True)
            except Exception as exc:  # noqa: BLE001 - skip a corrupt chunk; the framing goes on
                scan.problem = f"corrupt chunk: {type(exc).__name__}: {exc}".splitlines()[0][:200]
                scan.bad_chunks += 1
                continue
            scan.good_chunks += 1
            for r in inner:
                take(r)
        elif isinstance(rec, Metadata):
            if not in_summary:
                scan.metadata.append(rec)
        elif isinstance(rec, Footer):
            pass
        elif type(rec).__name__ == "DataEnd":
            in_summary = True
        elif not in_summary:
            take(rec)
    return scan


def _topic_infos(scan_list: list[McapScan]) -> list[TopicInfo]:
    topics: dict[str, TopicInfo] = {}
    for scan in scan_list:
        for cid, ch in scan.channels.items():
            schema = scan.schemas.get(ch.schema_id)
            t = topics.get(ch.topic)
            if t is None:
                t = topics[ch.topic] = TopicInfo(
                    name=ch.topic,
                    type=schema.name if schema else "",
                    offered_qos_profiles=parse_qos_profiles(ch.metadata.get("offered_qos_profiles", "")),
                    type_description_hash=ch.metadata.get("topic_type_hash", ""),
                    serialization_format=ch.message_encoding,
                )
            t.message_count += scan.counts.get(cid, 0)
    return list(topics.values())


def _rewrite_indexed(scan_path: Path, keep_original: bool) -> McapScan:
    """Copy the readable part of a summary-less .mcap into a new, fully indexed file in its place."""
    from mcap.writer import CompressionType, Writer

    tmp = scan_path.with_name(scan_path.name + ".reindex.tmp")
    compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
    state: dict[str, Any] = {"writer": None, "schema_ids": {}, "channel_ids": {}}
    out = open(tmp, "wb")  # noqa: SIM115 - closed below

    def writer_for(codec: str) -> Any:
        if state["writer"] is None:
            w = Writer(out, compression=compression.get(codec, CompressionType.NONE))
            w.start(profile="ros2", library="compander_sim_node.bag_tools reindex")
            state["writer"] = w
        return state["writer"]

    # Determine the chunk compression used by the original (first chunk) to keep it.
    from mcap.records import Chunk

    probe = McapScan(scan_path)
    codec = ""
    for rec in _iter_records(scan_path, probe):
        if isinstance(rec, Chunk):
            codec = rec.compression
            break

    def on_message(schema: Any, channel: Any, msg: Any) -> None:
        w = writer_for(codec)
        if channel is None:
            return
        if channel.id not in state["channel_ids"]:
            sid = 0
            if schema is not None:
                if schema.id not in state["schema_ids"]:
                    state["schema_ids"][schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                sid = state["schema_ids"][schema.id]
            state["channel_ids"][channel.id] = w.register_channel(
                channel.topic, channel.message_encoding, sid, dict(channel.metadata)
            )
        w.add_message(state["channel_ids"][channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)

    try:
        scan = scan_mcap(scan_path, on_message=on_message)
        w = writer_for(codec)
        for md in scan.metadata:
            w.add_metadata(md.name, dict(md.metadata))
        w.finish()
    finally:
        out.close()
    if keep_original:
        os.replace(scan_path, scan_path.with_name(scan_path.name + ".orig"))
    os.replace(tmp, scan_path)
    return scan


def _has_summary(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:  # noqa: BLE001 - no footer: truncated
        return False


def reindex(
    bag: str | os.PathLike[str], keep_original: bool = False, log=print, rewrite: bool = False
) -> dict[str, Any]:
    """Rebuild ``metadata.yaml`` of a bag directory from its .mcap files; a file without a summary (the
    writer was killed) is first rewritten as an indexed .mcap holding every message of its complete chunks
    (``rewrite``: every file, which also drops chunks that fail their CRC). Returns the new metadata mapping."""
    ensure_zstd()
    bag_dir = Path(bag)
    if bag_dir.is_file() and bag_dir.suffix == ".mcap":
        bag_dir = bag_dir.parent
    if not bag_dir.is_dir():
        raise BagError(f"{bag}: no such bag directory")
    files = sorted(
        (p for p in bag_dir.glob("*.mcap")),
        key=lambda p: (int(m.group(1)) if (m := re.search(r"_(\d+)\.mcap$", p.name)) else -1, p.name),
    )
    if not files:
        raise BagError(f"{bag_dir}: no .mcap files")
    custom: dict[str, str] = {}
    old = bag_dir / METADATA_FILE
    if old.is_file():
        try:
            custom = dict(read_metadata(bag_dir).get("custom_data") or {})
        except BagError:
            custom = {}
    scans: list[McapScan] = []
    for p in files:
        if _has_summary(p) and not rewrite:
            scan = scan_mcap(p)
        else:
            scan = _rewrite_indexed(p, keep_original)
            log(
                f"{p.name}: {'rewritten' if rewrite else 'no summary'} ({scan.problem or 'complete'}); "
                f"rewrote it indexed with {sum(scan.counts.values())} messages from {scan.good_chunks} "
                "complete chunks" + (f" ({scan.bad_chunks} corrupt chunks skipped)" if scan.bad_chunks else "")
            )
        scans.append(scan)
        for md in scan.metadata:
            if md.name == CUSTOM_DATA_RECORD and not custom:
                custom = dict(md.metadata)
            if md.name == "rosbag2" and not custom:
                try:
                    prev = load_yaml(md.metadata.get("serialized_metadata", "")) or {}
                    custom = dict(prev.get("custom_data") or {})
                except BagError:
                    pass
    infos = [
        FileInfo(
            path=s.path.name,
            starting_time_ns=s.start_ns or 0,
            duration_ns=(s.end_ns - s.start_ns) if s.start_ns is not None else 0,
            message_count=sum(s.counts.values()),
        )
        for s in scans
    ]
    meta = build_metadata(infos, _topic_infos(scans), custom)
    write_metadata(bag_dir, meta)
    return meta


# --------------------------------------------------------------------------------------------- CLI


def _info(bag: str) -> int:
    meta = read_metadata(bag)
    print(f"bag: {bag}")
    print(f"files: {', '.join(str(p) for p in meta['relative_file_paths'])}")
    print(f"duration: {int(meta['duration']['nanoseconds']) / 1e9:.3f} s, messages: {meta['message_count']}")
    for t in meta["topics_with_message_count"]:
        tm = t["topic_metadata"]
        print(f"  {tm['name']}  {tm['type']}  {t['message_count']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m compander_sim_node.bag_tools")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("reindex", help="rebuild metadata.yaml (and an indexed .mcap after a crash)")
    p.add_argument("bag")
    p.add_argument("--keep-original", action="store_true", help="keep a rewritten file as *.mcap.orig")
    p.add_argument("--rewrite", action="store_true", help="rewrite every file (drops chunks failing their CRC)")
    p = sub.add_parser("info", help="print the bag's metadata")
    p.add_argument("bag")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "reindex":
            meta = reindex(args.bag, keep_original=args.keep_original, rewrite=args.rewrite)
            print(
                f"{args.bag}: wrote {METADATA_FILE}: {meta['message_count']} messages, "
                f"{len(meta['topics_with_message_count'])} topics, {len(meta['files'])} file(s)"
            )
            return 0
        return _info(args.bag)
    except BagError as exc:
        print(f"bag_tools: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
