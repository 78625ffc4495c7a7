"""Upload throughput: `discern serve` receiving a dataset over HTTP, against `cp` of the same file on the same disk.

    python bench/upload_throughput.py [--size-mb 1024] [--repeat 3] [--dir bench/data/upload]

An upload streams the body to a staging file while hashing it (SHA-256), fsyncs it, validates it as a
robomimic file, indexes its demos in SQLite and renames it into the blob store; the client is curl, so the
client's own speed is not what is measured. `cp` is timed plain and followed by `sync` of the copy (the
upload fsyncs). Medians of --repeat runs. Writes bench/results/upload_throughput.md.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time
from pathlib import Path

from upload_service import Service, make_big_file, require_curl

RESULTS = Path(__file__).parent / "results"


def _time(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size-mb", type=int, default=1024)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--dir", type=Path, default=Path(__file__).parent / "data" / "upload")
    args = parser.parse_args()
    require_curl()
    args.dir.mkdir(parents=True, exist_ok=True)
    source = make_big_file(args.dir / f"bench_{args.size_mb}mb.hdf5", args.size_mb * 2**20)
    size = source.stat().st_size
    copy = args.dir / "copy.hdf5"
    mb = size / 2**20

    cp, cp_sync = [], []
    _time(["cp", str(source), str(copy)])  # warm the page cache with the source, as for the uploads
    for _ in range(args.repeat):
        copy.unlink(missing_ok=True)
        cp.append(_time(["cp", str(source), str(copy)]))
        copy.unlink()
        cp_sync.append(_time(["sh", "-c", f"cp '{source}' '{copy}' && sync '{copy}'"]))
    copy.unlink(missing_ok=True)

    service_dir = args.dir / "service"
    subprocess.run(["rm", "-rf", str(service_dir)], check=True)
    service = Service(service_dir)
    uploads: dict[str, list[float]] = {"raw": [], "multipart": []}
    try:
        for _ in range(args.repeat):
            for mode, times in uploads.items():
                seconds, status = service.upload(source, mode)
                if status != "201":
                    raise SystemExit(f"{mode} upload answered {status}")
                times.append(seconds)
                service.delete_all()
    finally:
        service.stop()
        subprocess.run(["rm", "-rf", str(service_dir)], check=True)

    cp_s, cp_sync_s = statistics.median(cp), statistics.median(cp_sync)
    lines = [
        f"# Upload throughput ({mb:.0f} MiB file, median of {args.repeat}, same disk)",
        "",
        "| how | seconds | MiB/s | upload / cp | upload / (cp + sync) |",
        "| --- | ---: | ---: | ---: | ---: |",
        f"| cp | {cp_s:.2f} | {mb / cp_s:.0f} | | |",
        f"| cp + sync | {cp_sync_s:.2f} | {mb / cp_sync_s:.0f} | | |",
    ]
    for mode, times in uploads.items():
        seconds = statistics.median(times)
        lines.append(f"| upload, {mode} | {seconds:.2f} | {mb / seconds:.0f} | {cp_s / seconds:.2f} | "
                     f"{cp_sync_s / seconds:.2f} |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "upload_throughput.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
