"""Throughput of BagWriter.write next to the raw mcap Writer, for ~700-byte messages.

Run: ``python bench/bench_bag.py [--messages N] [--size BYTES]``. Prints messages
per second for both writers (same chunk size, no compression), and for
reading the bag back with BagReader.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from piezoarm_ros.bag import DEFAULT_CHUNK_SIZE, BagReader, BagWriter  # noqa: E402

TOPIC = "/control/effort"
TYPE = "std_msgs/msg/Float64MultiArray"


def bench_bag_writer(directory: Path, payload: bytes, count: int) -> float:
    """Seconds to write ``count`` messages with BagWriter (flush thread on, 1 s period)."""
    writer = BagWriter(directory / "bag", flush_period_s=1.0)
    writer.add_topic(TOPIC, TYPE)
    start = time.perf_counter()
    for i in range(count):
        writer.write(TOPIC, payload, 1_000_000_000 + i * 1000)
    writer.close()
    return time.perf_counter() - start


def bench_raw_mcap(directory: Path, payload: bytes, count: int) -> float:
    """Seconds to write ``count`` messages with mcap's Writer directly."""
    with (directory / "raw.mcap").open("wb") as file:
        writer = Writer(file, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="bench")
        schema_id = writer.register_schema(TYPE, "ros2msg", b"float64[] data\n")
        channel_id = writer.register_channel(TOPIC, "cdr", schema_id)
        start = time.perf_counter()
        for i in range(count):
            time_ns = 1_000_000_000 + i * 1000
            writer.add_message(channel_id, time_ns, payload, time_ns, i)
        writer.finish()
    return time.perf_counter() - start


def bench_bag_reader(directory: Path) -> tuple[int, float]:
    """(messages, seconds) to iterate over the bag written by :func:`bench_bag_writer`."""
    start = time.perf_counter()
    with BagReader(directory / "bag") as reader:
        count = sum(1 for _ in reader.messages())
    return count, time.perf_counter() - start


def main() -> None:
    """Run the benchmarks and print their rates."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=200_000)
    parser.add_argument("--size", type=int, default=700, help="payload bytes per message")
    args = parser.parse_args()
    payload = b"\x00\x01\x00\x00" + bytes(args.size - 4)
    with tempfile.TemporaryDirectory() as tmp:
        directory = Path(tmp)
        raw = bench_raw_mcap(directory, payload, args.messages)
        ours = bench_bag_writer(directory, payload, args.messages)
        read, read_s = bench_bag_reader(directory)
    print(f"{args.messages} messages of {args.size} bytes, one core")
    print(f"  raw mcap Writer.add_message : {args.messages / raw:10.0f} msg/s")
    print(f"  BagWriter.write             : {args.messages / ours:10.0f} msg/s")
    print(f"  BagReader.messages          : {read / read_s:10.0f} msg/s")


if __name__ == "__main__":
    main()
