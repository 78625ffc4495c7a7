"""What one labeler's request costs the server on a compression bomb: peak memory and time per request.

    python bench/hostile_reads.py [--gib 4] [--dir bench/data/hostile] [--repo PATH]

Writes a valid one-demo robomimic file whose obs holds `--gib` GiB of gzip-compressed zeros (a few MB on disk),
uploads it to `discern serve` (a subprocess, curl as the client), then asks for trajectories (whole, strided,
windowed) and reports, per request, the status, the seconds and the server's peak resident memory above what it
held before (the kernel's VmHWM, reset before each request through /proc/PID/clear_refs). `--repo` runs the
server from another checkout (an older commit, to compare). Writes bench/results/hostile_reads.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from upload_service import Service, require_curl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for the tests' file makers
from tests.security.hostile_files import compression_bomb

RESULTS = Path(__file__).parent / "results"
MiB = 2**20


def _reset_peak(service: Service) -> None:
    Path(f"/proc/{service.process.pid}/clear_refs").write_text("5")  # VmHWM := VmRSS


def _get(service: Service, path: str) -> tuple[str, float, int]:
    """Status, seconds and peak memory above the resident set before, for one GET."""
    _reset_peak(service)
    before, _ = service.rss_bytes()
    started = time.perf_counter()
    status = service.curl(["-o", "/dev/null", "-w", "%{http_code}", f"{service.url}{path}"], check=False).stdout
    seconds = time.perf_counter() - started
    _, peak = service.rss_bytes()
    return status, seconds, max(peak - before, 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--gib", type=int, default=4)
    parser.add_argument("--dir", type=Path, default=Path(__file__).parent / "data" / "hostile")
    parser.add_argument("--repo", type=Path, default=None, help="run `discern serve` from this checkout")
    args = parser.parse_args()
    require_curl()
    args.dir.mkdir(parents=True, exist_ok=True)
    bomb = args.dir / f"bomb_{args.gib}gib.hdf5"
    if not bomb.exists():
        started = time.perf_counter()
        compression_bomb(bomb, args.gib * 1024)
        print(f"wrote {bomb} ({bomb.stat().st_size} bytes) in {time.perf_counter() - started:.1f} s")
    steps = args.gib * 1024 * 128

    service_dir = args.dir / "service"
    subprocess.run(["rm", "-rf", str(service_dir)], check=True)
    service = Service(service_dir.resolve(), cwd=args.repo)
    rows = []
    try:
        _reset_peak(service)
        before, _ = service.rss_bytes()
        seconds, status = service.upload(bomb, "raw")
        _, peak = service.rss_bytes()
        rows.append(("upload", status, seconds, max(peak - before, 0)))
        if status not in ("200", "201"):
            print(f"upload answered {status}")
        else:
            demo = "/api/v1/datasets/1/demos/demo_0/trajectory?keys=obs/robot0_eef_pos"
            stride = max(1, steps // 1024)
            for what, path in [
                (f"whole obs ({steps} x 1024 values)", demo),
                (f"every {stride}th step (1024 x 1024)", f"{demo}&stride={stride}"),
                ("window of 1000 steps", f"{demo}&start={steps // 2}&stop={steps // 2 + 1000}"),
            ]:
                status, seconds, grown = _get(service, path)
                rows.append((what, status, seconds, grown))
    finally:
        service.stop()
        subprocess.run(["rm", "-rf", str(service_dir)], check=True)

    commit = subprocess.run(["git", "-C", str(args.repo or Path(__file__).parent), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True, check=False).stdout.strip()  # "" outside git
    lines = [f"# Requests on a compression bomb ({args.gib} GiB of zeros in {bomb.stat().st_size / MiB:.1f} MiB)", "",
             f"`python bench/hostile_reads.py --gib {args.gib}`, server at commit {commit}, 2 cores.", "",
             "| request | status | seconds | server peak memory above before (MiB) |", "| --- | --- | --- | --- |"]
    lines += [f"| {what} | {status} | {seconds:.2f} | {grown / MiB:.0f} |" for what, status, seconds, grown in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.repo is None:
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / "hostile_reads.md").write_text(text)


if __name__ == "__main__":
    main()
