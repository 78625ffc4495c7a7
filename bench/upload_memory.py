"""Peak memory of `discern serve` while a 2 GB dataset is uploaded: it must stay flat, far below the file.

    python bench/upload_memory.py [--size-mb 2048] [--dir bench/data/upload]

Samples the server process's resident set (VmRSS) every 10 ms during a raw and a multipart upload (curl as
the client), and reads the kernel's peak (VmHWM) afterwards. Writes bench/results/upload_memory.md.
"""

from __future__ import annotations

import argparse
import subprocess
import threading
from pathlib import Path

from upload_service import Service, make_big_file, require_curl

RESULTS = Path(__file__).parent / "results"
MiB = 2**20


def _sample(service: Service, done: threading.Event, samples: list[int]) -> None:
    while not done.wait(0.01):
        samples.append(service.rss_bytes()[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size-mb", type=int, default=2048)
    parser.add_argument("--dir", type=Path, default=Path(__file__).parent / "data" / "upload")
    args = parser.parse_args()
    require_curl()
    args.dir.mkdir(parents=True, exist_ok=True)
    source = make_big_file(args.dir / f"bench_{args.size_mb}mb.hdf5", args.size_mb * MiB)
    size = source.stat().st_size

    service_dir = args.dir / "service"
    subprocess.run(["rm", "-rf", str(service_dir)], check=True)
    service = Service(service_dir)
    rows = []
    try:
        service.curl([f"{service.url}/api/v1/datasets"])  # the request path warmed up
        baseline, _ = service.rss_bytes()
        for mode in ("raw", "multipart"):
            samples: list[int] = []
            done = threading.Event()
            sampler = threading.Thread(target=_sample, args=(service, done, samples))
            sampler.start()
            seconds, status = service.upload(source, mode)
            done.set()
            sampler.join()
            if status != "201":
                raise SystemExit(f"{mode} upload answered {status}")
            _, peak = service.rss_bytes()
            rows.append((mode, seconds, max(samples), peak))
            service.delete_all()
    finally:
        service.stop()
        subprocess.run(["rm", "-rf", str(service_dir)], check=True)

    lines = [
        f"# Server memory while uploading a {size / MiB:.0f} MiB file",
        "",
        f"Resident set before the uploads: {baseline / MiB:.0f} MiB.",
        "",
        "| upload | seconds | highest sampled RSS (MiB) | peak RSS so far, VmHWM (MiB) | growth (MiB) | peak / file |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for mode, seconds, sampled, peak in rows:
        lines.append(f"| {mode} | {seconds:.1f} | {sampled / MiB:.0f} | {peak / MiB:.0f} | "
                     f"{(sampled - baseline) / MiB:.0f} | {peak / size:.3f} |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "upload_memory.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
