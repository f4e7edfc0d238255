"""Fuzz every wire codec with random and mutated inputs; count unhandled exceptions.

A codec may reject an input only with its own typed error (``CanFrameError`` subclasses
for the radars, the LW20 codecs' own errors); anything else escaping is an *unhandled*
exception, i.e. a bug that would crash a driver loop. Must be 0 for every codec.

Inputs per codec: one third pure random byte strings (0..40 bytes), two thirds mutations
(bit flips, "interesting" bytes, insertions, deletions, truncation, splices) of valid
seed encodings, so the fuzzer reaches deep decode paths, not just the first length check.

Targets: the µSharp frame decoder (+ F1/F2 merge), the T-79 decoder + scan assembler fed
a sequence of frames per input, and the LW20 targets listed in
``benchmarks/fuzz_targets_lw20.py`` (``TARGETS``: ``(name, callable(bytes))`` pairs, an
optional third element = the codec's typed error, an optional fourth = seed inputs). With
no typed error given, an exception counts as typed when its class is one of the
project's own (defined in a ``companion.`` module); builtin errors (``IndexError``, a bare
``ValueError``, ``struct.error``...) escaping a codec are unhandled.

Usage: ``python benchmarks/fuzz_codecs.py [--inputs N] [--seed S] [--json]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import random
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.drivers.can_frame import (  # noqa: E402
    CanFrame,
    CanFrameError,
    frame_from_bytes,
    frame_to_bytes,
)
from companion.drivers.health import DriverHealth  # noqa: E402
from companion.drivers.t79 import codec as t79  # noqa: E402
from companion.drivers.usharp import codec as usharp  # noqa: E402

FuzzFn = Callable[[bytes], object]
Target = tuple[str, FuzzFn, type[BaseException] | tuple[type[BaseException], ...] | None,
               Sequence[bytes]]
_INTERESTING = (0x00, 0x01, 0x7F, 0x80, 0xFE, 0xFF)


# --------------------------------------------------------------------------- µSharp
def fuzz_usharp(raw: bytes) -> None:
    msg = usharp.decode(frame_from_bytes(raw))
    if isinstance(msg, usharp.DataPart):
        usharp.merge(msg.sector, [msg]).targets()


def usharp_seeds(rng: random.Random) -> list[bytes]:
    frames = [usharp.encode_command(c) for c in usharp.Command]
    frames.append(usharp.encode_state([rng.randrange(256) for _ in range(8)]))
    for s in range(usharp.N_SECTORS):
        n = rng.randrange(6)
        frames += usharp.encode_sector(s, [rng.randrange(0x10000) for _ in range(n)],
                                       [rng.randrange(256) for _ in range(n)])
    return [frame_to_bytes(f) for f in frames]


# --------------------------------------------------------------------------- T-79
def _frames(raw: bytes) -> list[CanFrame | None]:
    """Input -> frames: [id hi, id lo, dlc, data...] repeated; invalid frames -> None."""
    out: list[CanFrame | None] = []
    i = 0
    while i + 3 <= len(raw):
        ident, dlc = (raw[i] << 8) | raw[i + 1], raw[i + 2] & 0x0F
        data = raw[i + 3:i + 3 + dlc]
        i += 3 + dlc
        try:
            out.append(CanFrame(ident, data))
        except CanFrameError:
            out.append(None)  # what the transport would count as malformed
    return out


def _serialise(frames: Sequence[CanFrame]) -> bytes:
    return b"".join(f.arbitration_id.to_bytes(2, "big") + bytes([len(f.data)]) + f.data
                    for f in frames)


def fuzz_t79(raw: bytes) -> None:
    """Decode a frame sequence and assemble scans for radars 0 and 1, as the driver does."""
    health = DriverHealth()
    assemblers = [t79.ScanAssembler(n, health) for n in (0, 1)]
    for frame in _frames(raw):
        if frame is None:
            continue
        try:
            msg = t79.decode(frame)
        except t79.T79FrameError:
            health.mark_malformed()
            continue
        for a in assemblers:
            scan = a.feed(msg)
            for t in () if scan is None else scan.raw + scan.tracked:
                t.bearing_rad(-1)


def t79_seeds(rng: random.Random) -> list[bytes]:
    seeds = []
    for _ in range(8):
        radar = rng.randrange(2)
        frames = [t79.encode_start(), t79.encode_ack(t79.CommandCode.START), t79.encode_sof(radar)]
        frames += [t79.encode_target(t79.Target(
            radar, rng.random() < 0.5, i, rng.randrange(256), rng.randrange(-32768, 32768),
            rng.randrange(-32768, 32768), rng.randrange(-32768, 32768)))
            for i in range(rng.randrange(6))]
        frames.append(t79.encode_eof(radar))
        seeds.append(_serialise(frames))
    return seeds


# --------------------------------------------------------------------------- harness
def mutate(rng: random.Random, data: bytes, seeds: Sequence[bytes]) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(7)
        if op == 0 and b:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[rng.randrange(len(b))] = rng.choice(_INTERESTING)
        elif op == 2:
            b.insert(rng.randrange(len(b) + 1), rng.randrange(256))
        elif op == 3 and b:
            del b[rng.randrange(len(b))]
        elif op == 4 and b:
            del b[rng.randrange(len(b)):]
        elif op == 5 and b:
            i = rng.randrange(len(b))
            b[i:i] = b[i:i + rng.randint(1, 8)]
        else:
            other = rng.choice(seeds)
            cut = rng.randrange(len(other) + 1)
            b = b[:rng.randrange(len(b) + 1)] + bytearray(other[cut:])
    return bytes(b)


def run_target(target: Target, n: int, rng: random.Random) -> dict:
    name, fn, typed, seeds = target
    seeds = list(seeds) or [b""]
    unhandled, examples = 0, []
    start = time.perf_counter()
    for i in range(n):
        if i % 3 == 0:
            raw = rng.randbytes(rng.randrange(41))
        else:
            raw = mutate(rng, rng.choice(seeds), seeds)
        try:
            fn(raw)
        except Exception as exc:  # classifying every escape is the point
            if (isinstance(exc, typed) if typed is not None
                    else type(exc).__module__.startswith("companion.")):
                continue
            unhandled += 1
            if len(examples) < 3:
                examples.append((raw.hex(), "".join(traceback.format_exception_only(exc))))
    return {"name": name, "inputs": n, "unhandled": unhandled,
            "seconds": round(time.perf_counter() - start, 2), "examples": examples}


def lw20_targets() -> list[Target]:
    path = ROOT / "benchmarks" / "fuzz_targets_lw20.py"
    if not path.exists():
        return []
    spec = importlib.util.spec_from_file_location("fuzz_targets_lw20", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out: list[Target] = []
    for entry in getattr(module, "TARGETS", None) or module.FUZZ_TARGETS:
        name, fn, *rest = entry
        typed = rest[0] if rest else None
        seeds = rest[1] if len(rest) > 1 else ()
        out.append((name, fn, typed, list(seeds)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=1_000_000, help="inputs per codec")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    targets: list[Target] = [
        ("usharp.decode", fuzz_usharp, CanFrameError, usharp_seeds(rng)),
        ("t79.decode+assemble", fuzz_t79, CanFrameError, t79_seeds(rng)),
        *lw20_targets(),
    ]
    results = [run_target(t, args.inputs, rng) for t in targets]
    if args.json:
        print(json.dumps({"codecs": [{k: r[k] for k in ("name", "inputs", "unhandled")}
                                     for r in results]}))
    else:
        print(f"{'codec':28} {'inputs':>10} {'unhandled':>10} {'seconds':>8}")
        for r in results:
            print(f"{r['name']:28} {r['inputs']:>10} {r['unhandled']:>10} {r['seconds']:>8}")
    for r in results:
        for raw, err in r["examples"]:
            print(f"UNHANDLED {r['name']}: input {raw}: {err.strip()}", file=sys.stderr)
    return 1 if any(r["unhandled"] for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
