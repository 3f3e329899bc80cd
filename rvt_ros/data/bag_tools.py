"""`rvt-ros bag info PATH...` and `rvt-ros bag repair PATH...`, and the MCAP salvage behind repair. No ROS here.

info: per bag folder (each PATH itself or every bag under it), then a total over all of them: duration, size, compression, per-topic
message counts and types, and the episode (task, variation, seed, description, success) from
metadata.yaml's custom_data or the bag's /sim/episode messages.

repair: a recording killed with SIGKILL has complete, flushed MCAP chunks and a torn tail, and no
metadata.yaml. `salvage_mcap()` reads every complete chunk (schemas, channels, messages) up to the
first torn or corrupt record; `repair_bag()` writes them into a fresh, indexed MCAP with
metadata.yaml (same compression and custom_data, from the bag's sidecar) and replaces the torn file.
"""
from __future__ import annotations

import argparse
import json
import shutil
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

from rvt_ros.data.bag import SIDECAR, BagError, BagWriter, episode_messages, find_bags, open_reader, read_metadata, recorded_episode

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F


# ------------------------------------------------------------------------------------ MCAP salvage
@dataclass
class Salvage:
    """What a (possibly torn) MCAP file still holds. messages: (channel_id, log_time_ns, data)."""

    schemas: dict = field(default_factory=dict)  # id -> (name, encoding, text)
    channels: dict = field(default_factory=dict)  # id -> (schema_id, topic, encoding, metadata dict)
    messages: list = field(default_factory=list)
    chunks: int = 0
    good_bytes: int = 0  # the file is intact up to here
    file_bytes: int = 0
    complete: bool = False  # the file has its footer (it was closed)
    problem: str = ""


class _Buf:
    def __init__(self, data: bytes):
        self.b, self.i = data, 0

    def take(self, n: int) -> bytes:
        if self.i + n > len(self.b):
            raise EOFError
        out = self.b[self.i : self.i + n]
        self.i += n
        return out

    def u16(self):
        return struct.unpack("<H", self.take(2))[0]

    def u32(self):
        return struct.unpack("<I", self.take(4))[0]

    def u64(self):
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode()


def _records(data: bytes):
    """(opcode, body) for each complete record; stops at the first torn one."""
    b = _Buf(data)
    while b.i < len(b.b):
        start = b.i
        try:
            op = b.take(1)[0]
            body = b.take(b.u64())
        except EOFError:
            b.i = start
            return
        yield op, body, b.i


def _inner(s: Salvage, op: int, body: bytes) -> None:
    b = _Buf(body)
    if op == _OP_SCHEMA:
        sid, name, enc = b.u16(), b.string(), b.string()
        s.schemas[sid] = (name, enc, b.take(b.u32()).decode())
    elif op == _OP_CHANNEL:
        cid, sid, topic, enc = b.u16(), b.u16(), b.string(), b.string()
        meta, mb = {}, _Buf(b.take(b.u32()))
        while mb.i < len(mb.b):
            k = mb.string()
            meta[k] = mb.string()
        s.channels[cid] = (sid, topic, enc, meta)
    elif op == _OP_MESSAGE:
        cid, _seq, log_time, _pub = b.u16(), b.u32(), b.u64(), b.u64()
        s.messages.append((cid, log_time, body[b.i :]))


def salvage_mcap(path) -> Salvage:
    """Read every complete record of an MCAP file, torn or not (see the module docstring)."""
    data = Path(path).read_bytes()
    s = Salvage(file_bytes=len(data))
    if not data.startswith(MAGIC):
        s.problem = "not an MCAP file (bad magic)"
        return s
    s.good_bytes = len(MAGIC)
    for op, body, end in _records(data[len(MAGIC) :]):
        try:
            if op == _OP_CHUNK:
                b = _Buf(body)
                _t0, _t1, size, _crc, compression = b.u64(), b.u64(), b.u64(), b.u32(), b.string()
                raw = b.take(b.u64())
                inner = DECOMPRESSORS[compression](raw, size)
                if len(inner) != size:
                    raise ValueError(f"chunk of {len(inner)} bytes, expected {size}")
                # parse into a scratch copy first: a corrupt chunk contributes nothing
                scratch = Salvage()
                for iop, ibody, _ in _records(inner):
                    _inner(scratch, iop, ibody)
                s.schemas.update(scratch.schemas)
                s.channels.update(scratch.channels)
                s.messages.extend(scratch.messages)
                s.chunks += 1
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                _inner(s, op, body)
            elif op == _OP_FOOTER:
                s.complete = True
            elif op == _OP_DATA_END:
                pass
        except Exception as e:  # noqa: BLE001 - corrupt bytes: keep what came before
            s.problem = f"corrupt record at byte {s.good_bytes}: {e}"
            return s
        s.good_bytes = len(MAGIC) + end
    if not s.complete:
        s.problem = f"torn after byte {s.good_bytes} of {s.file_bytes}"
    return s


def repair_bag(bag, keep_original: bool = False, force: bool = False) -> dict:
    """Rebuild a killed recording in place; returns a report dict (messages per topic, dropped bytes).
    Raises BagError when nothing can be salvaged."""
    bag = Path(bag)
    mcaps = sorted(bag.glob("*.mcap"))
    if not mcaps:
        raise BagError(f"{bag}: no .mcap file to repair")
    if (bag / "metadata.yaml").exists() and not force:
        try:
            with open_reader(bag) as reader:
                n = reader.message_count
            return {"bag": str(bag), "repaired": False, "message": f"bag is readable ({n} messages); nothing to do"}
        except Exception:  # noqa: BLE001 - unreadable despite metadata: repair it
            pass
    side = {}
    if (bag / SIDECAR).exists():
        try:
            side = json.loads((bag / SIDECAR).read_text())
        except ValueError:
            side = {}
    compression = side.get("compression", "storage")
    tmp = bag.with_name(bag.name + ".repairing")
    if tmp.exists():
        shutil.rmtree(tmp)
    counts: dict[str, int] = {}
    problems = []
    writer = BagWriter(tmp, compression=compression, custom_data=side.get("custom_data") or {}, flush_interval_s=1e9)
    try:
        for mcap in mcaps:
            s = salvage_mcap(mcap)
            if s.problem:
                problems.append(f"{mcap.name}: {s.problem}")
            for cid, (sid, topic, _enc, meta) in sorted(s.channels.items()):
                schema = s.schemas.get(sid)
                if schema is None:
                    continue
                qos = parse_qos(meta.get("offered_qos_profiles", "[]") or "[]")
                writer.add_topic(topic, schema[0], qos=qos or None)
            for cid, t_ns, data in s.messages:
                channel = s.channels.get(cid)
                if channel is None or not writer.has_topic(channel[1]):
                    continue
                if compression == "message":  # stored compressed: the writer compresses again

                    data = DECOMPRESSORS["zstd"](data, 0)
                writer.write(channel[1], t_ns, data)
                counts[channel[1]] = counts.get(channel[1], 0) + 1
        writer.close()
    except Exception:
        writer.abort()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if not counts:
        shutil.rmtree(tmp, ignore_errors=True)
        raise BagError(f"{bag}: no complete chunk to salvage ({'; '.join(problems) or 'empty'})")
    # swap: the new mcap and metadata in, the torn file out (or kept as .killed)
    for mcap in mcaps:
        if keep_original:
            mcap.rename(mcap.with_suffix(".mcap.killed"))
        else:
            mcap.unlink()
    for f in tmp.iterdir():
        target = bag / (f.name.replace(tmp.name, bag.name) if f.suffix == ".mcap" else f.name)
        f.replace(target)
    tmp.rmdir()
    # rosbags names the file after the folder it wrote; metadata.yaml must name the moved file
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"{tmp.name}.mcap", f"{bag.name}.mcap"))
    return {"bag": str(bag), "repaired": True, "messages": sum(counts.values()), "topics": counts, "problems": problems}


# ------------------------------------------------------------------------------------ info
def bag_summary(bag) -> dict:
    """{bag, duration_s, start_s, size_mb, compression, messages, topics: {topic: {type, count}}, episode}.
    Raises BagError for an unreadable bag."""
    bag = Path(bag)
    with open_reader(bag) as reader:
        by_topic = {}
        for c in reader.connections:
            t = by_topic.setdefault(c.topic, {"type": c.msgtype, "count": 0})
            t["count"] += c.msgcount
        meta = read_metadata(bag)
        messages = episode_messages(reader)
        episode = recorded_episode(meta) or (messages[0] if messages else None)
        last_episode = messages[-1] if messages else None
        compression = (meta or {}).get("compression_mode") or ""
        if not compression:
            side = bag / SIDECAR
            compression = json.loads(side.read_text()).get("compression", "") if side.exists() else ""
        size = sum(f.stat().st_size for f in bag.iterdir() if f.is_file())
        out = {
            "bag": str(bag),
            "duration_s": reader.duration * 1e-9 if reader.message_count else 0.0,
            "start_s": reader.start_time * 1e-9 if reader.message_count else 0.0,
            "size_mb": size / 1e6,
            "compression": compression or "none",
            "messages": reader.message_count,
            "topics": by_topic,
            "episode": episode,
        }
        if episode is not None and last_episode is not None:
            out["success"] = bool(last_episode.get("success"))
        return out


def format_summary(s: dict) -> str:
    lines = [f"bag:         {s['bag']}",
             f"duration:    {s['duration_s']:.3f} s (from {s['start_s']:.3f} s)",
             f"size:        {s['size_mb']:.2f} MB ({s['compression']} compression)",
             f"messages:    {s['messages']}"]
    ep = s.get("episode")
    if ep:
        lines.append(f"episode:     {ep.get('task')} variation {ep.get('variation')} seed {ep.get('seed')}: '{ep.get('description', '')}'"
                     + (f" (success: {s['success']})" if "success" in s else ""))
    else:
        lines.append("episode:     none (no /sim/episode)")
    lines.append("topics:")
    width = max([len(t) for t in s["topics"]] + [5])
    for topic, t in sorted(s["topics"].items()):
        lines.append(f"  {topic.ljust(width)}  {t['count']:7d}  {t['type']}")
    return "\n".join(lines)


def find_all_bags(paths: list[str], prog: str) -> list[Path] | None:
    """The bag folders at or under each path, in order, each once; None after printing why when a
    path does not exist or none holds a bag."""
    bags: list[Path] = []
    for path in paths:
        try:
            found = find_bags(path)
        except FileNotFoundError as e:
            print(f"{prog}: {e}", file=sys.stderr)
            return None
        if not found:
            print(f"{prog}: no bags under {path}", file=sys.stderr)
            return None
        bags += [b for b in found if b not in bags]
    return bags


def format_total(summaries: list[dict], unreadable: int) -> str:
    """One line over several bags: how many read, their messages, duration, size and episodes."""
    episodes = [s for s in summaries if s.get("episode")]
    succeeded = sum(bool(s.get("success")) for s in episodes)
    return (f"total: {len(summaries)} bag(s) readable, {unreadable} not; {sum(s['messages'] for s in summaries)} messages, "
            f"{sum(s['duration_s'] for s in summaries):.1f} s, {sum(s['size_mb'] for s in summaries):.1f} MB; "
            f"{len(episodes)} episode(s), {succeeded} succeeded")


def info(argv: list[str] | None = None) -> int:
    """`rvt-ros bag info PATH... [--json]`: one block per bag, then a total; 0 when every bag reads, 1 otherwise."""
    ap = argparse.ArgumentParser(prog="rvt-ros bag info", description="topics, counts, duration and episode metadata of bags")
    ap.add_argument("paths", nargs="+", metavar="PATH", help="bag folders, or folders of bag folders")
    ap.add_argument("--json", action="store_true", help="print JSON (a list, one object per bag) instead of text")
    args = ap.parse_args(argv)
    bags = find_all_bags(args.paths, "rvt-ros bag info")
    if bags is None:
        return 1
    bad = 0
    summaries = []
    for bag in bags:
        try:
            s = bag_summary(bag)
        except Exception as e:  # noqa: BLE001 - report every bad bag, go on with the rest
            bad += 1
            print(f"{bag}: unreadable: {e}", file=sys.stderr)
            continue
        summaries.append(s)
        if not args.json:
            print(format_summary(s) + "\n")
    if args.json:
        print(json.dumps(summaries, indent=2))
    elif len(bags) > 1:
        print(format_total(summaries, bad))
    return 1 if bad else 0


def repair(argv: list[str] | None = None) -> int:
    """`rvt-ros bag repair PATH... [--keep-original] [--force]`: 0 when every bag is readable afterwards."""
    ap = argparse.ArgumentParser(prog="rvt-ros bag repair", description="repair bags whose recorder was killed")
    ap.add_argument("paths", nargs="+", metavar="PATH", help="bag folders, or folders of bag folders")
    ap.add_argument("--keep-original", action="store_true", help="keep the torn file as <name>.mcap.killed")
    ap.add_argument("--force", action="store_true", help="rewrite bags that read fine too")
    args = ap.parse_args(argv)
    bags = find_all_bags(args.paths, "rvt-ros bag repair")
    if bags is None:
        return 1
    failed = 0
    for bag in bags:
        try:
            r = repair_bag(bag, keep_original=args.keep_original, force=args.force)
        except (BagError, OSError) as e:
            failed += 1
            print(f"{bag}: cannot repair: {e}", file=sys.stderr)
            continue
        if r["repaired"]:
            print(f"{bag}: repaired, {r['messages']} messages kept" + (f" ({'; '.join(r['problems'])})" if r["problems"] else ""))
            for topic, n in sorted(r["topics"].items()):
                print(f"  {topic}  {n}")
        else:
            print(f"{bag}: {r['message']}")
    return 1 if failed else 0
