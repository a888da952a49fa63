"""Set up (and take down) a field PC: ``fieldrig install`` / ``fieldrig uninstall``.

Everything the daemon's unit expects, from a clean Debian 12 or 13, each step
idempotent (a second run changes nothing and says so):

- the ``fieldrig`` system user, its ``fieldrig`` group (the cameras' USB nodes, the shots)
  and membership of ``dialout`` (the pulse box's serial port);
- the virtual environment ``/opt/fieldrig/venv`` with fieldrig and the cameras extra, and
  the daemon's documentation under ``/opt/fieldrig/docs`` (the unit's ``Documentation=``);
- ``/etc/fieldrig``: ``station.toml`` (the example, until edited), ``tokens.toml`` and
  ``fieldrig.env``, all ``0640 root:fieldrig``: root edits them, the daemon reads them;
- ``/var/lib/fieldrig/shots`` and the numba cache ``/var/cache/fieldrig/numba`` (shared with
  the command line: setgid group ``fieldrig``), filled by ``fieldrig precompile``;
- the udev rules (the pulse box's stable name, the cameras' USB ids), the unit and a
  journald drop-in (persistent, bounded logs).

``root`` is the file system to install into: ``/`` on the PC, a folder in the tests (users
are then written with ``useradd --prefix``, nothing is reloaded or restarted).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from fieldrig.errors import FieldrigError

USER = "fieldrig"
GROUP = "fieldrig"
SERIAL_GROUP = "dialout"
OPT = Path("opt/fieldrig")
VENV = OPT / "venv"
DOCS = OPT / "docs"
ETC = Path("etc/fieldrig")
STATE = Path("var/lib/fieldrig")
CACHE = Path("var/cache/fieldrig")
NUMBA_CACHE = CACHE / "numba"
UNIT = Path("etc/systemd/system/fieldrig.service")
RULES = Path("etc/udev/rules.d/99-fieldrig.rules")
JOURNALD = Path("etc/systemd/journald.conf.d/fieldrig.conf")
CONFIG_MODE = 0o640
"""Station, tokens and environment files: ``root:fieldrig``, read by the daemon, edited by root."""
PULSEBOX_SERIAL_PLACEHOLDER = "PB000123"

JOURNALD_CONF = """\
# fieldrig (fieldrig install): the daemon's log survives reboots (a shot's story is in it),
# within a bound that leaves the disk to the shots.
[Journal]
Storage=persistent
SystemMaxUse=1G
SystemKeepFree=4G
"""

ENV_TEMPLATE = """\
# Settings of the fieldrig daemon (docs/daemon.md), one FIELDRIG_<NAME>=value a line.
# FIELDRIG_HOST=0.0.0.0      # listen beyond loopback; allow the range's subnet too (INSTALL.md)
# FIELDRIG_PORT=8470
# FIELDRIG_FLUSH_INTERVAL_S=1.0
"""

TOKENS_TEMPLATE = """\
# Bearer tokens of the fieldrig daemon: add one with
#   sudo /opt/fieldrig/venv/bin/fieldrig token /etc/fieldrig/tokens.toml --name NAME --role operator
# (deploy/tokens.example.toml). Mode 0640 root:fieldrig.
"""


@dataclass
class Report:
    """What a run did, one line per step: ``(what, outcome)``."""

    lines: list[tuple[str, str]] = field(default_factory=list)
    say: Callable[[str], None] = print

    def __call__(self, what: str, outcome: str) -> None:
        self.lines.append((what, outcome))
        self.say(f"{outcome:>9}  {what}")

    def changed(self) -> list[tuple[str, str]]:
        return [(w, o) for w, o in self.lines if o not in ("unchanged", "kept", "todo")]

    def todo(self) -> list[str]:
        """What is left to the technician."""
        return [w for w, o in self.lines if o == "todo"]


@dataclass
class Layout:
    """The paths of one installation under ``root``."""

    root: Path

    def __truediv__(self, relative: Path | str) -> Path:
        return self.root / relative

    @property
    def live(self) -> bool:
        """Installing into the running system (reload udev and systemd, run the tools)."""
        return self.root.resolve() == Path("/")


def _run(command: list[str], what: str) -> str:
    try:
        done = subprocess.run(command, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        raise FieldrigError(f"{what}: {command[0]} is not installed") from None
    except subprocess.CalledProcessError as error:
        detail = (error.stderr or error.stdout or "").strip().splitlines()
        raise FieldrigError(f"{what}: `{' '.join(command)}` failed (exit {error.returncode})"
                            f"{': ' + detail[-1] if detail else ''}") from None
    return done.stdout


def _prefix(layout: Layout) -> list[str]:
    return [] if layout.live else ["--prefix", str(layout.root)]


def _entries(layout: Layout, name: str) -> dict[str, list[str]]:
    path = layout / "etc" / name
    if not path.exists():
        raise FieldrigError(f"{path}: missing; --root must hold a system's /etc (passwd, group, "
                            "shadow, gshadow)")
    rows = (line.split(":") for line in path.read_text().splitlines() if line and line[0] != "#")
    return {row[0]: row for row in rows}


def ids(layout: Layout) -> tuple[int, int] | None:
    """uid and gid of the service user in this installation (None before it exists)."""
    user = _entries(layout, "passwd").get(USER)
    return (int(user[2]), int(user[3])) if user else None


def ensure_user(layout: Layout, report: Report) -> None:
    groups = _entries(layout, "group")
    for group in (SERIAL_GROUP, GROUP):
        if group in groups:
            report(f"group {group}", "unchanged")
        else:
            _run(["groupadd", *_prefix(layout), "--system", group], f"group {group}")
            report(f"group {group}", "created")
    if USER not in _entries(layout, "passwd"):
        _run(["useradd", *_prefix(layout), "--system", "--gid", GROUP, "--groups", SERIAL_GROUP,
              "--home-dir", f"/{STATE}", "--no-create-home", "--shell", "/usr/sbin/nologin",
              "--comment", "fieldrig acquisition daemon", USER], f"user {USER}")
        report(f"user {USER} (groups {GROUP}, {SERIAL_GROUP})", "created")
        return
    members = _entries(layout, "group")[SERIAL_GROUP][3].split(",")
    if USER in members:
        report(f"user {USER} (groups {GROUP}, {SERIAL_GROUP})", "unchanged")
    else:
        _run(["usermod", *_prefix(layout), "--append", "--groups", SERIAL_GROUP, USER],
             f"user {USER}")
        report(f"user {USER} added to {SERIAL_GROUP}", "updated")


def _chown(path: Path, owner: tuple[int, int] | None) -> bool:
    """Set the owner where we may (root); False when nothing needed doing."""
    if owner is None or os.geteuid() != 0:
        return False
    st = path.lstat()
    if (st.st_uid, st.st_gid) == owner:
        return False
    os.chown(path, *owner, follow_symlinks=False)
    return True


def ensure_dir(path: Path, mode: int, owner: tuple[int, int] | None, report: Report) -> None:
    existed = path.is_dir()
    path.mkdir(parents=True, exist_ok=True)
    changed = _chown(path, owner)
    if (path.stat().st_mode & 0o7777) != mode:
        path.chmod(mode)
        changed = True
    report(f"{path} ({mode:04o})", "unchanged" if existed and not changed else
           "updated" if existed else "created")


def ensure_file(path: Path, text: str, mode: int, owner: tuple[int, int] | None, report: Report,
                replace: bool = True) -> None:
    """Write ``text`` unless the file holds it (``replace=False``: only when absent), then
    enforce mode and owner."""
    existed = path.exists()
    changed = False
    if not existed or (replace and path.read_text() != text):
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.name + ".partial")
        partial.write_text(text)
        partial.chmod(mode)
        partial.replace(path)
        changed = True
    changed |= _chown(path, owner)
    if (path.stat().st_mode & 0o7777) != mode:
        path.chmod(mode)
        changed = True
    outcome = "created" if not existed else "updated" if changed else \
        "unchanged" if replace else "kept"
    report(str(path), outcome)


def _group_owner(layout: Layout) -> tuple[int, int] | None:
    found = ids(layout)
    return (0, found[1]) if found else None


def udev_rules(source: Path, serial: str | None, installed: Path) -> str:
    """The rules file with the pulse box's USB serial: the one given, else the one already
    installed (a re-run keeps it), else the placeholder."""
    text = (source / "deploy" / "99-fieldrig.rules").read_text()
    if serial is None and installed.exists():
        found = re.search(r'ATTRS\{serial\}=="([^"]*)", SYMLINK\+="fieldrig-pulsebox"',
                          installed.read_text())
        serial = found.group(1) if found else None
    if serial is not None:
        if not re.fullmatch(r"[A-Za-z0-9._-]+", serial):
            raise FieldrigError(f"--pulsebox-serial {serial!r}: letters, digits, '.', '_', '-' only")
        text = text.replace(f'ATTRS{{serial}}=="{PULSEBOX_SERIAL_PLACEHOLDER}"',
                            f'ATTRS{{serial}}=="{serial}"')
    return text


def ensure_venv(layout: Layout, source: Path, python: str, pip_args: list[str], upgrade: bool,
                report: Report) -> None:
    """The venv, created with fieldrig in it when missing; ``upgrade`` installs ``source``
    into an existing one (a new release)."""
    venv = layout / VENV
    fieldrig = venv / "bin" / "fieldrig"
    if not (venv / "bin" / "python").exists():
        made = subprocess.run([python, "-m", "venv", str(venv)], capture_output=True, text=True)
        if made.returncode != 0 and layout.live and "ensurepip" in made.stdout + made.stderr:
            # Debian's python3 makes venvs only with its python3-venv package.
            shutil.rmtree(venv, ignore_errors=True)
            _run(["apt-get", "install", "-y", "python3-venv"], "python3-venv (for the venv)")
            report("python3-venv", "installed")
            made = subprocess.run([python, "-m", "venv", str(venv)], capture_output=True, text=True)
        if made.returncode != 0:
            said = (made.stderr or made.stdout).strip().splitlines() or ["no output"]
            raise FieldrigError(f"venv {venv}: `{python} -m venv` failed: {said[-1]}")
        report(f"venv {venv}", "created")
    if fieldrig.exists() and not upgrade:
        report(f"fieldrig in {venv}", "unchanged")
        return
    _run([str(venv / "bin" / "pip"), "install", "--quiet", *pip_args,
          f"{source.resolve()}[cameras]"], f"fieldrig into {venv}")
    report(f"fieldrig[cameras] from {source} into {venv}", "installed")


def precompile_cache(layout: Layout, owner: tuple[int, int] | None, report: Report) -> None:
    """``fieldrig precompile`` into the shared numba cache, then the cache made the group's."""
    cache = layout / NUMBA_CACHE
    compiled = None
    with subprocess.Popen([str(layout / VENV / "bin" / "fieldrig"), "precompile",
                           "--cache", str(cache)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) as child:
        assert child.stderr is not None
        for line in child.stderr:  # its progress, passed on
            report.say(line.rstrip())
            found = re.search(r"(\d+) kernels compiled", line)
            compiled = int(found.group(1)) if found else compiled
    if child.returncode != 0:
        raise FieldrigError(f"fieldrig precompile into {cache} failed (exit {child.returncode})")
    for folder, dirs, files in os.walk(cache):
        for name in dirs:
            path = Path(folder) / name
            _chown(path, owner)
            path.chmod(0o2770)
        for name in files:
            path = Path(folder) / name
            _chown(path, owner)
            path.chmod(0o660)
    report(f"numba cache {cache} (every kernel compiled)", "unchanged" if compiled == 0 else "updated")


def install(root: Path, source: Path, *, pulsebox_serial: str | None = None,
            python: str = "/usr/bin/python3", pip_args: list[str] | None = None,
            upgrade: bool = False, precompile: bool = True,
            report: Report | None = None) -> Report:
    """Install (or bring up to date) a field PC under ``root`` from the release folder
    ``source`` (a fieldrig checkout or unpacked release: deploy/, systemd/, docs/)."""
    report = report or Report()
    layout = Layout(root)
    for needed in ("deploy/99-fieldrig.rules", "deploy/station.example.toml",
                   "systemd/fieldrig.service", "docs/daemon.md", "deploy/INSTALL.md"):
        if not (source / needed).exists():
            raise FieldrigError(f"--source {source}: no {needed} (give the fieldrig release folder)")
    if not layout.live and not (layout / "etc").is_dir():
        raise FieldrigError(f"--root {root}: no etc/ folder (passwd, group, shadow, gshadow)")
    ensure_user(layout, report)
    service = ids(layout)
    config = _group_owner(layout)
    ensure_dir(layout / OPT, 0o755, None, report)
    ensure_venv(layout, source, python, pip_args or [], upgrade, report)
    ensure_dir(layout / DOCS, 0o755, None, report)
    for doc in ("docs/daemon.md", "deploy/INSTALL.md"):
        ensure_file(layout / DOCS / Path(doc).name, (source / doc).read_text(), 0o644, None, report)
    ensure_dir(layout / ETC, 0o750, config, report)
    ensure_file(layout / ETC / "station.toml", (source / "deploy/station.example.toml").read_text(),
                CONFIG_MODE, config, report, replace=False)
    ensure_file(layout / ETC / "tokens.toml", TOKENS_TEMPLATE, CONFIG_MODE, config, report,
                replace=False)
    ensure_file(layout / ETC / "fieldrig.env", ENV_TEMPLATE, CONFIG_MODE, config, report,
                replace=False)
    ensure_dir(layout / STATE, 0o750, service, report)
    ensure_dir(layout / STATE / "shots", 0o750, service, report)
    ensure_dir(layout / CACHE, 0o750, service, report)
    ensure_dir(layout / NUMBA_CACHE, 0o2770, service, report)
    rules = layout / RULES
    ensure_file(rules, udev_rules(source, pulsebox_serial, rules), 0o644, None, report)
    if PULSEBOX_SERIAL_PLACEHOLDER in rules.read_text():
        report("pulse box serial: placeholder (give --pulsebox-serial, INSTALL.md step 3)", "todo")
    ensure_file(layout / JOURNALD, JOURNALD_CONF, 0o644, None, report)
    ensure_file(layout / UNIT, (source / "systemd/fieldrig.service").read_text(), 0o644, None, report)
    if precompile:
        precompile_cache(layout, service, report)
    if layout.live:
        changed = {what for what, _ in report.changed()}
        _reload(report, udev=str(rules) in changed, units=str(layout / UNIT) in changed,
                journald=str(layout / JOURNALD) in changed)
    return report


def _reload(report: Report, udev: bool = True, units: bool = True, journald: bool = True) -> None:
    """Make udev, systemd and journald read what changed."""
    if udev and shutil.which("udevadm"):
        _run(["udevadm", "control", "--reload"], "udev rules")
        _run(["udevadm", "trigger"], "udev rules")
        report("udev rules reloaded, devices re-triggered", "done")
    if Path("/run/systemd/system").is_dir():
        if units or journald:
            _run(["systemctl", "daemon-reload"], "systemd")
            report("systemd reloaded", "done")
        if journald:
            _run(["systemctl", "restart", "systemd-journald"], "journald")
            report("journald restarted (persistent log)", "done")


def uninstall(root: Path, *, purge: bool = False, report: Report | None = None) -> Report:
    """Take fieldrig off the PC: the unit, the rules, the journald drop-in, /opt/fieldrig and
    the cache. Shots (/var/lib/fieldrig) are never removed; ``purge`` also removes
    /etc/fieldrig and the user and group."""
    report = report or Report()
    layout = Layout(root)
    if not layout.live and not (layout / "etc").is_dir():
        raise FieldrigError(f"--root {root}: no etc/ folder: not a system fieldrig was installed in")
    if layout.live and Path("/run/systemd/system").is_dir() and (layout / UNIT).exists():
        subprocess.run(["systemctl", "disable", "--now", "fieldrig"], capture_output=True)
        report("fieldrig.service stopped and disabled", "done")
    targets = [layout / UNIT, layout / RULES, layout / JOURNALD, layout / OPT, layout / CACHE]
    if purge:
        targets.append(layout / ETC)
    for path in targets:
        if path.is_dir():
            shutil.rmtree(path)
            report(str(path), "removed")
        elif path.exists():
            path.unlink()
            report(str(path), "removed")
        else:
            report(str(path), "unchanged")
    if purge:
        if USER in _entries(layout, "passwd"):
            _run(["userdel", *_prefix(layout), USER], f"user {USER}")
            report(f"user {USER}", "removed")
        if GROUP in _entries(layout, "group"):
            _run(["groupdel", *_prefix(layout), GROUP], f"group {GROUP}")
            report(f"group {GROUP}", "removed")
    if (layout / STATE).exists():
        report(f"{layout / STATE} (shots are never removed)", "kept")
    if layout.live:
        _reload(report)
    return report
