"""LW20 codec throughput: MMI lines and LWNX packets decoded per second (stream parsers).

WHY: at the fastest rate (388 Hz) the driver must decode far faster than the wire on a
Raspberry-Pi-class CPU; this prints the margin. Usage:
``python benchmarks/lw20_codecs.py [--n N] [--json]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from report import emit

from companion.drivers.lw20 import lwnx, mmi


def bench_mmi(n: int) -> float:
    wire = b"".join(mmi.format_distance("ldf", (k % 10000) / 100, 0, True) for k in range(n))
    parser = mmi.MmiStreamParser()
    start = time.perf_counter()
    items = sum(len(parser.feed(wire[i:i + 256])) for i in range(0, len(wire), 256))
    elapsed = time.perf_counter() - start
    assert items == n
    return n / elapsed


def bench_lwnx(n: int) -> float:
    mask = lwnx.mask_of(("first_median", "first_strength"))
    wire = b"".join(lwnx.Packet(44, lwnx.encode_distance_data(
        {"first_median": k % 10000, "first_strength": 50}, mask)).encode() for k in range(n))
    parser = lwnx.LwnxStreamParser(64)
    start = time.perf_counter()
    count = 0
    for i in range(0, len(wire), 256):
        for pkt in parser.feed(wire[i:i + 256]):
            lwnx.decode_distance_data(pkt.data, mask)
            count += 1
    elapsed = time.perf_counter() - start
    assert count == n
    return n / elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=50_000, help="frames per codec")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result = {"mmi_lines_per_s": round(bench_mmi(args.n)),
              "lwnx_cmd44_per_s": round(bench_lwnx(args.n)), "wire_max_hz": 388}
    emit(result, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
