"""Clear errors of the test-VM runner that need no VM (fast tier)."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
RUNNER = REPO_ROOT / "deploy" / "vm" / "run.sh"
PREPARE = REPO_ROOT / "deploy" / "vm" / "prepare.sh"


def run(args, **env):
    return subprocess.run([str(a) for a in args], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=60, env={**os.environ, **env})


def test_missing_qemu_is_a_clear_error_with_status_125(tmp_path):
    result = run([RUNNER, "--", "true"], HIL_VM_QEMU="no-such-qemu-binary",
                 HIL_VM_CACHE=str(tmp_path / "cache"))
    assert result.returncode == 125
    assert "'no-such-qemu-binary' not found" in result.stderr
    assert "qemu-system-x86" in result.stderr
    assert not (tmp_path / "cache").exists()  # nothing prepared


def test_missing_kernel_package_is_a_clear_error(tmp_path):
    result = run([PREPARE], HIL_VM_CACHE=str(tmp_path / "cache"),
                 HIL_VM_KERNEL_DEB=str(tmp_path / "no-such-kernel.deb"), HIL_VM_QEMU="true")
    assert result.returncode == 125
    assert "hil-vm: error:" in result.stderr
    # either a tool is missing on this machine, or the .deb: both are named
    assert "no-such-kernel.deb" in result.stderr or "install" in result.stderr


def test_bad_options_are_refused():
    no_command = run([RUNNER])
    assert no_command.returncode == 125 and "no command given" in no_command.stderr
    bad_timeout = run([RUNNER, "--timeout", "soon", "--", "true"])
    assert bad_timeout.returncode == 125
    assert "--timeout must be a positive integer" in bad_timeout.stderr
    unknown = run([RUNNER, "--frobnicate", "--", "true"])
    assert unknown.returncode == 125 and "unknown option --frobnicate" in unknown.stderr


def test_vm_scripts_parse():
    scripts = sorted((REPO_ROOT / "deploy").rglob("*.sh"))
    assert len(scripts) >= 6
    for script in scripts:
        shell = "bash" if "bash" in script.read_text().splitlines()[0] else "sh"
        result = run([shell, "-n", script])
        assert result.returncode == 0, f"{script}: {result.stderr}"
