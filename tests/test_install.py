"""`fieldrig install` into a temporary root, the unit as installed there, and uninstall."""

from __future__ import annotations

import inspect
import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

from fieldrig.install import CONFIG_MODE, install, uninstall

from .conftest import REPO

SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
HOST_UNITS = next((p for p in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system"))
                   if (p / "sysinit.target").exists()), None)
needs_root_tools = pytest.mark.skipif(
    os.geteuid() != 0 or not shutil.which("useradd") or not Path("/usr/bin/python3").exists(),
    reason="installing into a root folder needs root (useradd --prefix, chown), useradd and "
           "/usr/bin/python3")


def clean_debian_etc(root: Path) -> None:
    """The /etc a clean Debian has as far as users go: root, and the dialout group."""
    etc = root / "etc"
    etc.mkdir(parents=True)
    (etc / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (etc / "group").write_text("root:x:0:\ndialout:x:20:\n")
    (etc / "shadow").write_text("root:*:19000:0:99999:7:::\n")
    (etc / "gshadow").write_text("root:*::\ndialout:*::\n")
    for name in ("shadow", "gshadow"):
        (etc / name).chmod(0o640)


def entries(root: Path, name: str) -> dict[str, list[str]]:
    lines = (root / "etc" / name).read_text().splitlines()
    return {row[0]: row for row in (line.split(":") for line in lines)}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A field PC installed into a folder (fieldrig into its venv without dependencies:
    the layout is under test here, precompile in test_precompile)."""
    root = tmp_path_factory.mktemp("fieldpc")
    clean_debian_etc(root)
    report = install(root, REPO, pulsebox_serial="PB4242", pip_args=["--no-deps"],
                     precompile=False, report=None)
    return root, report


@needs_root_tools
def test_install_creates_the_user_groups_and_files_with_their_modes(installed):
    root, _ = installed
    user = entries(root, "passwd")["fieldrig"]
    assert user[5] == "/var/lib/fieldrig" and user[6] == "/usr/sbin/nologin"
    groups = entries(root, "group")
    assert "fieldrig" in groups["dialout"][3].split(",")
    uid, gid = int(user[2]), int(groups["fieldrig"][2])
    assert int(user[3]) == gid

    def owner_mode(relative: str) -> tuple[int, int, int]:
        st = (root / relative).stat()
        return st.st_uid, st.st_gid, stat.S_IMODE(st.st_mode)

    for config in ("station.toml", "tokens.toml", "fieldrig.env"):
        assert owner_mode(f"etc/fieldrig/{config}") == (0, gid, CONFIG_MODE)
    assert owner_mode("etc/fieldrig") == (0, gid, 0o750)
    assert owner_mode("var/lib/fieldrig/shots") == (uid, gid, 0o750)
    assert owner_mode("var/cache/fieldrig/numba") == (uid, gid, 0o2770)
    assert os.access(root / "opt/fieldrig/venv/bin/fieldrig", os.X_OK)
    assert (root / "opt/fieldrig/docs/daemon.md").read_text() == (REPO / "docs/daemon.md").read_text()
    unit = (root / "etc/systemd/system/fieldrig.service").read_text()
    assert unit == (REPO / "systemd/fieldrig.service").read_text()
    assert "file:///opt/fieldrig/docs/daemon.md" in unit  # the documentation the unit names exists
    rules = (root / "etc/udev/rules.d/99-fieldrig.rules").read_text()
    assert 'ATTRS{serial}=="PB4242", SYMLINK+="fieldrig-pulsebox"' in rules
    assert "Storage=persistent" in (root / "etc/systemd/journald.conf.d/fieldrig.conf").read_text()
    from fieldrig.service.auth import TokenStore

    TokenStore.load(root / "etc/fieldrig/tokens.toml")  # the daemon starts with it as made


@needs_root_tools
def test_a_second_install_changes_nothing_and_keeps_what_was_edited(installed):
    root, _ = installed
    station = root / "etc/fieldrig/station.toml"
    station.write_text(station.read_text().replace("range-3-evk4", "range-7"))
    (root / "etc/fieldrig/tokens.toml").chmod(0o644)  # loosened by hand: put back
    again = install(root, REPO, precompile=False, report=None)
    assert again.changed() == [(str(root / "etc/fieldrig/tokens.toml"), "updated")]
    assert stat.S_IMODE((root / "etc/fieldrig/tokens.toml").stat().st_mode) == CONFIG_MODE
    assert "range-7" in station.read_text()
    # The pulse box serial given the first time stays without the option.
    rules = (root / "etc/udev/rules.d/99-fieldrig.rules").read_text()
    assert 'ATTRS{serial}=="PB4242"' in rules
    assert install(root, REPO, precompile=False, report=None).changed() == []


@needs_root_tools
@pytest.mark.skipif(SYSTEMD_ANALYZE is None or HOST_UNITS is None,
                    reason="systemd-analyze (package systemd) and the host's unit files are needed")
def test_systemd_analyze_verify_passes_on_the_unit_as_installed(installed):
    root, _ = installed
    # verify --root resolves the unit's dependencies (sysinit.target, ...) inside the root.
    units = root / "usr/lib/systemd/system"
    if not units.exists():
        shutil.copytree(HOST_UNITS, units, symlinks=True)
    done = subprocess.run([SYSTEMD_ANALYZE, "verify", f"--root={root}", "fieldrig.service"],
                          capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout + done.stderr == "", done.stdout + done.stderr


@needs_root_tools
def test_uninstall_keeps_the_shots_and_purge_removes_config_and_user(installed):
    root, _ = installed  # the last test of the installed folder
    shot = root / "var/lib/fieldrig/shots/shot1.h5"
    shot.write_bytes(b"irreplaceable")
    uninstall(root, report=None)
    for gone in ("etc/systemd/system/fieldrig.service", "etc/udev/rules.d/99-fieldrig.rules",
                 "etc/systemd/journald.conf.d/fieldrig.conf", "opt/fieldrig", "var/cache/fieldrig"):
        assert not (root / gone).exists(), gone
    assert (root / "etc/fieldrig/station.toml").exists() and "fieldrig" in entries(root, "passwd")
    uninstall(root, purge=True, report=None)
    assert not (root / "etc/fieldrig").exists()
    assert "fieldrig" not in entries(root, "passwd") and "fieldrig" not in entries(root, "group")
    assert shot.read_bytes() == b"irreplaceable"


def test_install_names_what_is_missing(tmp_path):
    from fieldrig.errors import FieldrigError

    with pytest.raises(FieldrigError, match=r"--source .*no deploy/99-fieldrig.rules"):
        install(tmp_path, tmp_path, precompile=False, report=None)
    with pytest.raises(FieldrigError, match=r"--root .*no etc/"):
        install(tmp_path / "empty", REPO, precompile=False, report=None)


def test_udev_rules_give_the_cameras_neuromorphic_drivers_opens():
    udev = pytest.importorskip("neuromorphic_drivers.udev", reason="the cameras extra")
    pattern = r'ATTRS\{idVendor\}=="([0-9a-f]+)", ATTRS\{idProduct\}=="([^"]+)"'
    theirs = set(re.findall(pattern, inspect.getsource(udev)))
    rules = (REPO / "deploy/99-fieldrig.rules").read_text()
    ours = {m.groups() for m in re.finditer(pattern + r', GROUP="fieldrig", MODE="0660"', rules)}
    assert theirs and ours == theirs


def test_the_tokens_file_mode_is_the_same_everywhere_it_is_written():
    documented = f"{CONFIG_MODE:04o} root:fieldrig"
    for path in ("deploy/tokens.example.toml", "deploy/INSTALL.md"):
        assert documented in (REPO / path).read_text(), path


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze (package systemd) is needed")
def test_the_unit_is_rated_3_or_lower_by_systemd_analyze_security():
    # --threshold counts tenths of the printed level (the unit's 1.5 passes at 15, fails at 14):
    # 3.0 is 30; "--threshold=3" would ask for 0.3.
    done = subprocess.run([SYSTEMD_ANALYZE, "security", "--offline=true", "--threshold=30",
                           str(REPO / "systemd/fieldrig.service")], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr
    level = float(re.search(r"Overall exposure level for fieldrig.service: ([\d.]+)", done.stdout)[1])
    assert level <= 3.0
