"""What a traced call did on the device: busy and idle time, kernels and host syncs, read from a
`jax.profiler.trace` directory (its `*.xplane.pb`, through `jax.profiler.ProfileData`).

`summarize(trace_dir, per=steps)` returns one dict:
  span_ms        first kernel start to last kernel end on the device's stream lines
  busy_ms        the union of the kernels' intervals over those lines (concurrent kernels count once)
  idle_share     1 - busy / span: where the device waited on the host (launches, loop predicates
                 copied back, the host's own work between launches). The profiler itself slows the
                 host's launches, so read it against the untraced call: on one H100 at 32768 lanes the
                 traced span was 1.7x the untraced time per step, and the busy time 0.98x of it
  kernels        kernel (and memcpy) events on the stream lines
  d2h_copies     device-to-host copies among them (a while loop's predicate is one per iteration)
  top            [(kernel, total_ms, count, source)] by total time, the 25 largest
  thunks         [(thunk, total_ms, count)]: the same by the HLO op that launched the kernels (a
                 command buffer, XLA's CUDA graph of a run of fusions, is one thunk of many kernels)
and each count and time divided by `per` as *_per_step. With the compiled program's HLO text
(`jit(f).lower(...).compile().as_text()`) each top entry also names the source of its HLO
instruction (the op_name and file:line XLA keeps as metadata), so a fusion reads as the code it
came from. Where the trace has no device plane (a
CPU run) the device fields are None and `lines` lists what the trace holds, so a new trace layout
shows itself instead of reading as zero.

Run as a script on a directory to print its summary: python benchmarks/gpu_trace.py TRACE_DIR [--per N]
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib
import re


def _xplane(trace_dir: str | pathlib.Path) -> pathlib.Path:
    found = sorted(pathlib.Path(trace_dir).rglob("*.xplane.pb"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise FileNotFoundError(f"gpu_trace: no *.xplane.pb under {trace_dir}")
    return found[-1]


def _union_ns(intervals: list[tuple[float, float]]) -> float:
    total, end = 0.0, float("-inf")
    for s, e in sorted(intervals):
        if e <= end:
            continue
        total += e - max(s, end)
        end = e
    return total


def _is_d2h(name: str, stats: dict) -> bool:
    text = (name + " " + " ".join(str(v) for v in stats.values())).lower()
    return "memcpy" in text and any(k in text for k in ("dtoh", "d2h", "device to host", "devicetohost"))


def hlo_sources(hlo_text: str) -> dict[str, str]:
    """{instruction name: 'op_name @ file:line'} from an HLO module's text, for every instruction
    with metadata (the fusions and custom calls a trace's kernels are named after)."""
    out = {}
    for m in re.finditer(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}", hlo_text, re.M):
        meta = dict(re.findall(r'(\w+)=("(?:[^"\\]|\\.)*"|\S+)', m.group(2)))
        op = meta.get("op_name", "").strip('"')
        where = f"{pathlib.Path(meta.get('source_file', '').strip(chr(34))).name}:{meta.get('source_line', '')}"
        out[m.group(1)] = f"{op[-160:]} @ {where}"
    return out


def summarize(trace_dir: str | pathlib.Path, per: float = 1.0, hlo_text: str | None = None) -> dict:
    """The device summary of the newest trace under trace_dir (module docstring); per: what the
    *_per_step fields divide by (the physics steps the traced call ran); hlo_text: the traced
    program's compiled HLO, to name each top entry's source."""
    from jax.profiler import ProfileData

    pd = ProfileData.from_file(str(_xplane(trace_dir)))
    lines, intervals, d2h, kernels = [], [], 0, 0
    by_kernel: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    by_thunk: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    first_seen: dict[str, tuple[str, bool]] = {}  # kernel name -> (its thunk, is a D2H copy): stats read once
    for plane in pd.planes:
        for line in plane.lines:
            device_stream = plane.name.startswith("/device:") and "stream" in line.name.lower()
            n = 0
            for ev in line.events:
                n += 1
                if not device_stream:
                    continue
                name = ev.name
                if name not in first_seen:
                    stats = dict(ev.stats)
                    first_seen[name] = (str(stats.get("hlo_op") or name), _is_d2h(name, stats))
                thunk, is_d2h = first_seen[name]
                kernels += 1
                d2h += is_d2h
                start, dur = ev.start_ns, ev.duration_ns
                intervals.append((start, start + dur))
                by_kernel[name][0] += dur
                by_kernel[name][1] += 1
                by_thunk[thunk][0] += dur
                by_thunk[thunk][1] += 1
            lines.append({"plane": plane.name, "line": line.name, "events": n})
    if not intervals:
        return {"span_ms": None, "busy_ms": None, "idle_share": None, "kernels": 0, "d2h_copies": 0, "top": [],
                "thunks": [], "lines": lines}  # fmt: skip
    span = max(e for _, e in intervals) - min(s for s, _ in intervals)
    busy = _union_ns(intervals)
    sources = hlo_sources(hlo_text) if hlo_text else {}
    # a kernel is named after its HLO fusion with '.' written '_' (loop_add_fusion_3: loop_add_fusion.3)
    source = lambda k: sources.get(k) or sources.get(re.sub(r"_(\d+)$", r".\1", k), "")  # noqa: E731
    top = sorted(by_kernel.items(), key=lambda kv: -kv[1][0])[:25]
    thunks = sorted(by_thunk.items(), key=lambda kv: -kv[1][0])[:25]
    out = {
        "span_ms": span / 1e6,
        "busy_ms": busy / 1e6,
        "idle_share": 1.0 - busy / span if span > 0 else 0.0,
        "kernels": kernels,
        "d2h_copies": d2h,
        "top": [(name, t / 1e6, int(n), source(name)) for name, (t, n) in top],
        "thunks": [(name, t / 1e6, int(n)) for name, (t, n) in thunks],
        "lines": [ln for ln in lines if ln["plane"].startswith("/device:")],
    }
    out.update({f"{k}_per_step": out[k] / per for k in ("span_ms", "busy_ms", "kernels", "d2h_copies")})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trace_dir")
    ap.add_argument("--per", type=float, default=1.0, help="divide counts and times by this (physics steps)")
    args = ap.parse_args()
    print(json.dumps(summarize(args.trace_dir, args.per), indent=1))


if __name__ == "__main__":
    main()
