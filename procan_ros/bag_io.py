"""rosbag2 bags with MCAP storage: an incremental writer and readers (no node, no rclpy needed).

Layout (what ``ros2 bag record -s mcap`` writes in Jazzy): a directory ``<name>/`` holding
``<name>_0.mcap`` and, after a clean close, ``metadata.yaml`` (version 9, key
``rosbag2_bagfile_information``). MCAP: profile ``ros2``; one schema per type, encoding
``ros2msg`` (the type's ``.msg`` text, then each dependency after a line of 80 ``=`` and
``MSG: pkg/msg/Type``); one channel per topic, message encoding ``cdr``, channel metadata
``offered_qos_profiles`` (YAML text) and ``topic_type_hash`` (RIHS01); zstd chunks; a metadata
record ``rosbag2`` (``serialized_metadata``) and the indexed summary at the end.

Why the ``mcap`` writer and not ``rosbags.rosbag2.Writer``: rosbags 0.11.9 has neither a chunk size
nor a flush, writes ``MSG: pkg/Type`` (ROS 1 style) separators and no ``topic_type_hash``. The
``mcap`` writer has ``chunk_size`` and a public ``flush()`` that closes the open chunk.

Crash safety: chunks close at ``chunk_size`` bytes (default 1 MiB) or ``flush_period_s`` (default
1 s, checked on each write and by :meth:`BagWriter.flush_if_due`), and every byte goes straight to
the OS (no user-space buffer), so after a SIGKILL everything up to the last closed chunk can be read
back with :func:`read_messages_recovering` (the file then has no summary and no metadata.yaml).

Timestamps are integer nanoseconds (the recorder's receive time, as rosbag2 records it); message
payloads are CDR bytes as ``rclpy.serialization.serialize_message`` makes them.
"""
from __future__ import annotations

import heapq
import io
import json
import logging
import os
import re
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Union

import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer as McapWriter

LOG = logging.getLogger(__name__)

METADATA_VERSION = 9
CHUNK_SIZE = 1 << 20  # bytes (uncompressed) before a chunk closes
FLUSH_PERIOD_S = 1.0  # a non-empty chunk closes at the latest this long after the last close
DELIMITER = "=" * 80
INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE as rosbag2 writes it: sec 9223372036, nsec 854775807

PathLike = Union[str, os.PathLike]


class BagError(Exception):
    """A bag that cannot be written or read (message says which path and why)."""


# ---------------------------------------------------------------------------------------------
# QoS profiles, in the v9 form rosbag2 writes (enums as lower-case names, durations as sec/nsec)

_QOS_ENUMS = {  # integer values of the v4..v8 metadata (rmw enums)
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"],
}


def _duration(ns: int) -> Dict[str, int]:
    return {"sec": int(ns) // 1_000_000_000, "nsec": int(ns) % 1_000_000_000}


def qos_profile(reliability: str = "reliable", durability: str = "volatile", depth: int = 10,
                history: str = "keep_last", liveliness: str = "automatic",
                deadline_ns: int = INFINITE_NS, lifespan_ns: int = INFINITE_NS,
                liveliness_lease_duration_ns: int = INFINITE_NS,
                avoid_ros_namespace_conventions: bool = False) -> Dict:
    """One offered QoS profile as a metadata.yaml v9 entry (durations in ns, stored as sec/nsec)."""
    return {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": _duration(deadline_ns),
        "lifespan": _duration(lifespan_ns), "liveliness": liveliness,
        "liveliness_lease_duration": _duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def qos_from_rclpy(profile) -> Dict:
    """A v9 entry from an ``rclpy.qos.QoSProfile`` (e.g. a publisher's from get_publishers_info_by_topic)."""
    return qos_profile(
        reliability=profile.reliability.name.lower(), durability=profile.durability.name.lower(),
        depth=profile.depth, history=profile.history.name.lower(),
        liveliness=profile.liveliness.name.lower(), deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions)


def parse_qos_profiles(value) -> List[Dict]:
    """Offered QoS profiles from metadata.yaml (v9 list, or v4..v8 YAML text with integer enums)
    or from MCAP channel metadata (YAML text), normalized to v9 entries."""
    if not value:
        return []
    items = yaml.safe_load(value) if isinstance(value, str) else value
    out = []
    for item in items or []:
        entry = dict(item)
        for key, names in _QOS_ENUMS.items():
            v = entry.get(key, "unknown")
            if isinstance(v, int):
                v = names[v] if 0 <= v < len(names) else "unknown"
            entry[key] = str(v).lower()
        out.append(entry)
    return out


# ---------------------------------------------------------------------------------------------
# Message definitions and type hashes from <prefix>/share/<pkg>/msg/<Type>.{msg,json}

def _share_dirs() -> List[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in dict.fromkeys(prefixes)]


def _interface_file(msgtype: str, suffix: str) -> Optional[Path]:
    parts = msgtype.split("/")
    if len(parts) != 3:
        return None
    pkg, kind, name = parts
    for share in _share_dirs():
        candidate = share / pkg / kind / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def _nested_types(fielddesc) -> Iterator[str]:
    """Type names a rosbags field description refers to (through arrays and sequences)."""
    from rosbags.interfaces import Nodetype

    kind, rest = fielddesc
    if kind == Nodetype.NAME:
        yield rest
    elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        yield from _nested_types(rest[0])


@lru_cache(maxsize=None)
def _parsed(msgtype: str):
    """(raw .msg text, [dependency type names]) or None when no .msg is installed."""
    from rosbags.typesys import get_types_from_msg

    path = _interface_file(msgtype, ".msg")
    if path is None:
        return None
    text = path.read_text(encoding="utf-8")
    types = get_types_from_msg(text, msgtype)
    _, fields = types[msgtype][:2]
    deps = []
    for _, desc in fields:
        deps.extend(t for t in _nested_types(desc) if t not in deps)
    return text, deps


def message_definition(msgtype: str) -> Tuple[str, str]:
    """(schema encoding, full definition) for ``pkg/msg/Type``, as rosbag2 stores it.

    The type's own ``.msg`` text comes first; every (transitive) dependency follows once, in
    breadth-first order, after ``'=' * 80`` and ``MSG: pkg/msg/Type``. A type whose ``.msg`` is not
    installed gives ``('', '')`` (rosbag2 does the same: the bag stays playable, not decodable).
    """
    top = _parsed(msgtype)
    if top is None:
        return "", ""
    parts = [top[0]]
    seen = {msgtype}
    queue = deque(top[1])
    while queue:
        dep = queue.popleft()
        if dep in seen:
            continue
        seen.add(dep)
        parsed = _parsed(dep)
        if parsed is None:
            LOG.warning("definition of %s (used by %s) not found", dep, msgtype)
            continue
        text = parsed[0]
        parts.append(f"{DELIMITER}\nMSG: {dep}\n{text}")
        queue.extend(parsed[1])
    return "ros2msg", "\n".join(p.rstrip("\n") for p in parts) + "\n"


@lru_cache(maxsize=None)
def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash of ``pkg/msg/Type`` from its installed ``.json``; '' if unknown."""
    path = _interface_file(msgtype, ".json")
    if path is None:
        return ""
    for entry in json.loads(path.read_text(encoding="utf-8")).get("type_hashes", []):
        if entry.get("type_name") == msgtype:
            return entry.get("hash_string", "")
    return ""


# ---------------------------------------------------------------------------------------------
# Writing

class _WriteThroughFile:
    """Unbuffered output for the MCAP writer: each write reaches the OS at once, so a SIGKILL
    loses nothing the writer has already emitted (the writer itself buffers the open chunk)."""

    def __init__(self, path: Path):
        self._raw = open(path, "xb", buffering=0)

    def write(self, data) -> int:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += self._raw.write(view[done:])
        return done

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._raw.close()


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel_id: int
    offered_qos_profiles: List[Dict]
    type_hash: str
    serialization_format: str = "cdr"
    count: int = 0


class BagWriter:
    """Write a rosbag2 (MCAP storage) bag incrementally.

    ``BagWriter(path)`` creates the directory ``path`` (which must not exist, or be empty) and
    ``<name>_0.mcap`` in it. Register topics with :meth:`add_topic`, write serialized messages
    with :meth:`write`, and :meth:`close` (or use it as a context manager) to write the summary and
    ``metadata.yaml``. ``custom_data`` (str -> str) goes to metadata.yaml ``custom_data``.
    """

    def __init__(self, path: PathLike, *, chunk_size: int = CHUNK_SIZE,
                 flush_period_s: float = FLUSH_PERIOD_S, compression: str = "zstd",
                 custom_data: Optional[Mapping[str, str]] = None):
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path} exists and is not an empty directory; not overwriting")
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = f"{self.path.name}_0.mcap"
        self.mcap_path = self.path / self.file_name
        self.flush_period_s = float(flush_period_s)
        self.custom_data: Dict[str, str] = dict(custom_data or {})
        self._topics: Dict[str, _Topic] = {}
        self._schemas: Dict[str, int] = {}
        self._start_ns: Optional[int] = None
        self._end_ns: Optional[int] = None
        self._last_flush = time.monotonic()
        self._stream = _WriteThroughFile(self.mcap_path)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE,
                "none": CompressionType.NONE}[compression]
        self._mcap = McapWriter(self._stream, chunk_size=int(chunk_size), compression=comp)
        self._mcap.start(profile="ros2", library="procan_ros.bag_io (mcap python writer)")
        self.closed = False

    # -- topics
    def add_topic(self, topic: str, msgtype: str, *,
                  offered_qos_profiles: Sequence[Dict] = (), type_description_hash: Optional[str] = None,
                  serialization_format: str = "cdr") -> None:
        """Register ``topic`` (``pkg/msg/Type``) with the QoS its publishers offer (v9 entries,
        see :func:`qos_profile`). A second call for the same topic and type does nothing."""
        self._check_open()
        known = self._topics.get(topic)
        if known is not None:
            if known.msgtype != msgtype:
                raise BagError(f"topic {topic} already recorded as {known.msgtype}, not {msgtype}")
            return
        if msgtype not in self._schemas:
            encoding, text = message_definition(msgtype)
            if not encoding:
                LOG.warning("no message definition for %s: bag records it undecodable", msgtype)
            self._schemas[msgtype] = self._mcap.register_schema(msgtype, encoding, text.encode())
        digest = type_hash(msgtype) if type_description_hash is None else type_description_hash
        profiles = [dict(p) for p in offered_qos_profiles]
        channel_id = self._mcap.register_channel(
            topic, serialization_format, self._schemas[msgtype],
            {"offered_qos_profiles": _qos_text(profiles), "topic_type_hash": digest})
        self._topics[topic] = _Topic(topic, msgtype, channel_id, profiles, digest, serialization_format)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write an MCAP metadata record (str -> str) now: unlike metadata.yaml ``custom_data``
        it is in the file from the start, so a crashed recording still carries it."""
        self._check_open()
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def set_offered_qos_profiles(self, topic: str, profiles: Sequence[Dict]) -> None:
        """Update a topic's offered QoS (e.g. a new publisher): goes to metadata.yaml at close."""
        self._topics[topic].offered_qos_profiles = [dict(p) for p in profiles]

    @property
    def topics(self) -> Dict[str, str]:
        """topic -> type of every registered topic."""
        return {t.name: t.msgtype for t in self._topics.values()}

    @property
    def message_counts(self) -> Dict[str, int]:
        return {t.name: t.count for t in self._topics.values()}

    # -- messages
    def write(self, topic: str, data: bytes, timestamp_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized message (CDR bytes) received at ``timestamp_ns`` (ns)."""
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"topic {topic} is not registered (add_topic first)")
        ts = int(timestamp_ns)
        self._mcap.add_message(entry.channel_id, log_time=ts, data=bytes(data),
                               publish_time=ts if publish_time_ns is None else int(publish_time_ns),
                               sequence=entry.count)
        entry.count += 1
        self._start_ns = ts if self._start_ns is None else min(self._start_ns, ts)
        self._end_ns = ts if self._end_ns is None else max(self._end_ns, ts)
        self.flush_if_due()

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and hand everything to the OS."""
        self._check_open()
        self._mcap.flush()
        self._last_flush = time.monotonic()

    def flush_if_due(self) -> None:
        """:meth:`flush` when ``flush_period_s`` has passed since the last one."""
        if not self.closed and time.monotonic() - self._last_flush >= self.flush_period_s:
            self.flush()

    # -- closing
    def metadata(self) -> Dict:
        """The ``rosbag2_bagfile_information`` mapping (metadata.yaml v9) as it stands now."""
        start = self._start_ns or 0
        duration = (self._end_ns - self._start_ns) if self._start_ns is not None else 0
        count = sum(t.count for t in self._topics.values())
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.msgtype,
                                    "serialization_format": t.serialization_format,
                                    "offered_qos_profiles": t.offered_qos_profiles,
                                    "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for t in self._topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": count}],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": "jazzy",
        }

    def close(self) -> None:
        """Write the MCAP summary and ``metadata.yaml``; the bag is then complete and indexed."""
        if self.closed:
            return
        info = self.metadata()
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(info)})
        self._mcap.finish()
        self._stream.close()
        self.closed = True
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(_dump_yaml({"rosbag2_bagfile_information": info}), encoding="utf-8")
        tmp.replace(self.path / "metadata.yaml")

    def abort(self) -> None:
        """Stop without summary or metadata.yaml (what a crash leaves: readable by recovery)."""
        if not self.closed:
            self._stream.close()
            self.closed = True

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f"bag {self.path} is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.close()
        except Exception:
            self.abort()
            raise


def _dump_yaml(data) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False)


def _qos_text(profiles: Sequence[Dict]) -> str:
    return _dump_yaml(list(profiles)).strip() if profiles else ""


# ---------------------------------------------------------------------------------------------
# Reading

class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    timestamp_ns: int  # receive time (MCAP log_time), ns
    data: bytes  # serialized (CDR) message


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    serialization_format: str = "cdr"
    offered_qos_profiles: List[Dict] = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


class _StrictRead:
    """A read-only stream whose ``read(n)`` fails with EndOfFile when fewer than n bytes are left,
    so a record cut by a crash ends the scan instead of being parsed from partial bytes."""

    def __init__(self, raw):
        self._raw = raw

    def read(self, n: int = -1) -> bytes:
        from mcap.exceptions import EndOfFile

        data = self._raw.read(n)
        if n is not None and n > 0 and len(data) < n:
            raise EndOfFile()
        return data


def _scan(path: Path, topics: Optional[set] = None) -> Iterator[Tuple[str, object]]:
    """Records of an MCAP file read front to back, tolerating a truncated tail.

    Yields ("channel", (channel, schema)) and ("message", BagMessage); messages of one chunk come
    sorted by log time. Stops quietly (logging why) at the first incomplete or corrupt record.
    """
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}

    def handle(record) -> Iterator[Tuple[str, object]]:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            if record.id not in channels:
                channels[record.id] = record
                yield "channel", (record, schemas.get(record.schema_id))
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None or (topics is not None and channel.topic not in topics):
                return
            schema = schemas.get(channel.schema_id)
            yield "message", BagMessage(channel.topic, schema.name if schema else "",
                                        record.log_time, bytes(record.data))

    with open(path, "rb") as raw:
        reader = StreamReader(_StrictRead(io.BufferedReader(raw)), emit_chunks=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    out = [item for r in inner for item in handle(r)]
                    yield from (i for i in out if i[0] == "channel")
                    yield from sorted((i for i in out if i[0] == "message"),
                                      key=lambda i: i[1].timestamp_ns)
                elif isinstance(record, (DataEnd, Footer)):
                    return
                else:
                    yield from handle(record)
        except Exception as exc:  # noqa: BLE001 - McapError, CRC, zstd, struct errors: a cut tail
            LOG.info("%s: stopped reading at a damaged or incomplete record (%s: %s)",
                     path, type(exc).__name__, exc)


def read_messages_recovering(path: PathLike, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
    """Messages of a possibly truncated MCAP file (or of every .mcap of a bag directory), read
    sequentially without the summary: everything in complete chunks is returned, a cut chunk
    is dropped. Messages are in file order, sorted by time within each chunk."""
    wanted = set(topics) if topics else None
    for file in _bag_files(Path(path)):
        for kind, item in _scan(file, wanted):
            if kind == "message":
                yield item


def _bag_files(path: Path) -> List[Path]:
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"bag {path} does not exist")
    meta = _load_metadata(path)
    if meta is not None:
        names = meta.get("relative_file_paths") or [f["path"] for f in meta.get("files", [])]
        files = [path / n for n in names]
        bad = [f for f in files if not f.name.endswith(".mcap")]
        if meta.get("storage_identifier", "mcap") != "mcap" or bad:
            raise BagError(f"bag {path}: only MCAP storage without file compression is supported "
                           f"(storage {meta.get('storage_identifier')!r}, files {names})")
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"bag {path}: files listed in metadata.yaml are missing: {missing}")
        return files

    def index(p: Path):
        m = re.search(r"_(\d+)\.mcap$", p.name)
        return (int(m.group(1)) if m else -1, p.name)

    files = sorted(path.glob("*.mcap"), key=index)
    if not files:
        raise BagError(f"bag {path}: no metadata.yaml and no .mcap file")
    return files


def _load_metadata(path: Path) -> Optional[Dict]:
    file = path / "metadata.yaml"
    if not file.is_file():
        return None
    try:
        data = yaml.safe_load(file.read_text(encoding="utf-8"))
        return data["rosbag2_bagfile_information"]
    except (yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{file}: not a rosbag2 metadata file ({exc})") from None


def _indexed_summary(file: Path):
    """The MCAP summary of a cleanly closed file, or None (truncated, or no chunk index)."""
    try:
        with open(file, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - any damage means: read it linearly instead
        return None
    if summary is None or not summary.chunk_indexes:
        return None
    return summary


class BagReader:
    """Read a rosbag2 MCAP bag (written by :class:`BagWriter` or ``ros2 bag record -s mcap``),
    a bag directory without metadata.yaml (crashed recording), or a single ``.mcap`` file.

    ``topics``: name -> :class:`TopicInfo` (type, offered QoS, hash, count); ``start_ns`` /
    ``end_ns``: receive times of the first and last message (None when empty); ``metadata``: the
    metadata.yaml mapping or None; ``complete``: every file has its summary (clean close).
    """

    def __init__(self, path: PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist")
        self.metadata = _load_metadata(self.path) if self.path.is_dir() else None
        self.files = _bag_files(self.path)
        self._summaries = {f: _indexed_summary(f) for f in self.files}
        self.complete = all(s is not None for s in self._summaries.values())
        self.topics: Dict[str, TopicInfo] = {}
        counts: Dict[str, int] = {}
        times: List[int] = []  # first and last receive time of each file, ns
        for file, summary in self._summaries.items():
            if summary is not None:
                stats = summary.statistics
                if stats is not None and stats.message_count:
                    times += [stats.message_start_time, stats.message_end_time]
                pairs = [(c, summary.schemas.get(c.schema_id)) for c in summary.channels.values()]
                for channel, schema in pairs:
                    self._add_channel(channel, schema)
                    n = stats.channel_message_counts.get(channel.id, 0) if stats else 0
                    counts[channel.topic] = counts.get(channel.topic, 0) + n
            else:
                for kind, item in _scan(file):
                    if kind == "channel":
                        self._add_channel(*item)
                    else:
                        counts[item.topic] = counts.get(item.topic, 0) + 1
                        times.append(item.timestamp_ns)
        self.start_ns: Optional[int] = min(times) if times else None  # first message of the bag
        self.end_ns: Optional[int] = max(times) if times else None  # last message of the bag
        for name, n in counts.items():
            self.topics[name].message_count = n
        if self.metadata:  # metadata.yaml is authoritative for QoS and hashes where it has them
            for entry in self.metadata.get("topics_with_message_count", []):
                meta = entry.get("topic_metadata", {})
                info = self.topics.get(meta.get("name"))
                if info is None:
                    continue
                qos = parse_qos_profiles(meta.get("offered_qos_profiles"))
                info.offered_qos_profiles = qos or info.offered_qos_profiles
                info.type_description_hash = meta.get("type_description_hash") or info.type_description_hash

    def _add_channel(self, channel: Channel, schema: Optional[Schema]) -> None:
        if channel.topic in self.topics:
            return
        self.topics[channel.topic] = TopicInfo(
            name=channel.topic, msgtype=schema.name if schema else "",
            serialization_format=channel.message_encoding,
            offered_qos_profiles=parse_qos_profiles(channel.metadata.get("offered_qos_profiles", "")),
            type_description_hash=channel.metadata.get("topic_type_hash", ""))

    @property
    def custom_data(self) -> Dict[str, str]:
        return dict((self.metadata or {}).get("custom_data") or {})

    @property
    def message_count(self) -> int:
        return sum(t.message_count for t in self.topics.values())

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """All messages (of ``topics``, default all) in receive-time order across files."""
        wanted = list(topics) if topics else None
        streams = [self._file_messages(f, wanted) for f in self.files]
        return heapq.merge(*streams, key=lambda m: m.timestamp_ns)

    def _file_messages(self, file: Path, topics: Optional[List[str]]) -> Iterator[BagMessage]:
        if self._summaries[file] is None:
            yield from read_messages_recovering(file, topics)
            return
        with open(file, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(topics=topics,
                                                                          log_time_order=True):
                yield BagMessage(channel.topic, schema.name if schema else "", message.log_time,
                                 bytes(message.data))


def open_reader(path: PathLike) -> BagReader:
    """Open a bag for reading (see :class:`BagReader`)."""
    return BagReader(path)


def iter_messages(path: PathLike, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
    """(topic, msgtype, timestamp_ns, raw_bytes) of a bag, in time order."""
    return open_reader(path).messages(topics)
