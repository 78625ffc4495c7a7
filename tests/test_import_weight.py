"""The API and the CLI start without torch: it costs seconds and hundreds of MB, and only workers train."""

from __future__ import annotations

import subprocess
import sys


def test_the_api_app_cli_and_label_check_do_not_import_torch():
    code = (
        "import sys\n"
        "import server.app, server.cli, server.jobs.service\n"
        "from worker.l2d.data import check_labels\n"
        "check_labels({f'd{i}': 'good' if i % 2 else 'bad' for i in range(4)}, 2)\n"
        "print('torch' in sys.modules)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"
