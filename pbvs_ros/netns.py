"""Hosts on one machine for tests and benchmarks: Linux network namespaces on a bridge (no rclpy).

`HostNetwork(("a", "b", "c"))` makes one network namespace per host and one more, the switch,
holding a bridge. Each host has one interface, `eth0`, a veth pair to a port of the bridge, with
the address 198.18.0.N/24 (the benchmarking range of RFC 2544, never routed), loopback up and
multicast on, so that DDS discovers across the hosts as on a real subnet. A process runs on a
host through `ip netns exec` (`argv`); `link(host, up=False)` pulls the host's cable, and
`block_multicast` makes multicast discovery impossible (no host may join a group), for a test of
discovery without it. Everything is deleted when the block ends, a test's failure included: the
processes still in a namespace are killed first.

Needs root and iproute2's `ip`: `unavailable()` says which is missing, for a skip or an error.
Namespaces are named `pbvs<PID>-<host>`, so that runs in parallel (pytest-xdist) never meet; those of
a run killed before its teardown are deleted by the next run.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from typing import Sequence

SUBNET = "198.18.0"  # /24 of the benchmarking range 198.18.0.0/15 (RFC 2544)
INTERFACE = "eth0"  # a host's interface, inside its namespace
BRIDGE = "br0"
STALE = re.compile(r"pbvs(\d+)-.+")  # a namespace of this module's, by the PID of the run that made it


class HostNetworkError(RuntimeError):
    """An `ip` command failed: its command line and what it printed."""


def unavailable() -> str | None:
    """Why test hosts cannot be made here (no root, no `ip`, no network namespaces, bridges or veth
    pairs); None if they can. It makes and deletes one namespace with a bridge and a veth pair."""
    if os.geteuid() != 0:
        return "network namespaces need root (run as root, or in CI)"
    if shutil.which("ip") is None:
        return "network namespaces need iproute2's `ip`, which is not on PATH"
    probe = f"pbvs{os.getpid()}-probe"
    try:
        ip("netns", "add", probe)
        try:
            ip("-n", probe, "link", "add", BRIDGE, "type", "bridge")
            ip("-n", probe, "link", "add", INTERFACE, "type", "veth", "peer", "name", "port-0")
        finally:
            subprocess.run(["ip", "netns", "delete", probe], capture_output=True)
    except HostNetworkError as error:
        return str(error)
    return None


def in_netns(ns: str, argv: Sequence[str]) -> list[str]:
    """`argv` run in network namespace `ns`: `ip netns exec` replaces itself with the command (same
    PID, so signals reach the command itself)."""
    return ["ip", "netns", "exec", ns, *argv]


def listed() -> list[str]:
    """The named network namespaces (`ip netns list`); empty without `ip`."""
    if shutil.which("ip") is None:
        return []
    done = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    return [line.split()[0] for line in done.stdout.splitlines() if line.strip()] if done.returncode == 0 else []


def ip(*args: str) -> str:
    """Run `ip ARGS`; its output, or HostNetworkError saying what failed."""
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise HostNetworkError(f"ip {' '.join(args)}: {done.stderr.strip() or f'exit {done.returncode}'}")
    return done.stdout


class HostNetwork:
    """Hosts (network namespaces) on one bridge, made on entering the block and deleted on leaving it."""

    def __init__(self, hosts: Sequence[str], prefix: str | None = None) -> None:
        if len(set(hosts)) != len(hosts) or not 0 < len(hosts) < 250:
            raise ValueError(f"hosts must be 1 to 249 distinct names, got {list(hosts)}")
        self.hosts = tuple(hosts)
        self.prefix = prefix or f"pbvs{os.getpid()}"
        self.made: list[str] = []  # namespaces made so far, deleted in reverse

    def netns(self, host: str) -> str:
        """The network namespace of `host`."""
        if host not in self.hosts:
            raise KeyError(f"no host {host!r}: the hosts are {', '.join(self.hosts)}")
        return f"{self.prefix}-{host}"

    @property
    def switch(self) -> str:
        return f"{self.prefix}-switch"

    def address(self, host: str) -> str:
        """The IPv4 address of `host` on the bridge."""
        return f"{SUBNET}.{self.hosts.index(host) + 1}"

    def argv(self, host: str, argv: Sequence[str]) -> list[str]:
        """`argv` run on `host`."""
        return in_netns(self.netns(host), argv)

    def __enter__(self) -> "HostNetwork":
        try:
            self._make()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _make(self) -> None:
        remove_stale()
        self._add(self.switch)
        ip("-n", self.switch, "link", "add", BRIDGE, "type", "bridge")
        ip("-n", self.switch, "link", "set", BRIDGE, "up")
        for host in self.hosts:
            ns = self.netns(host)
            self._add(ns)
            ip("-n", ns, "link", "set", "lo", "up")
            port = f"port-{self.hosts.index(host)}"
            ip("link", "add", INTERFACE, "netns", ns, "type", "veth", "peer", "name", port, "netns", self.switch)
            ip("-n", self.switch, "link", "set", port, "master", BRIDGE)
            ip("-n", self.switch, "link", "set", port, "up")
            ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", INTERFACE)
            ip("-n", ns, "link", "set", INTERFACE, "multicast", "on")
            ip("-n", ns, "link", "set", INTERFACE, "up")

    def _add(self, ns: str) -> None:
        if ns in listed():
            raise HostNetworkError(f"network namespace {ns} exists already (left by a killed run? `ip netns delete {ns}`)")
        ip("netns", "add", ns)
        self.made.append(ns)

    def link(self, host: str, up: bool) -> None:
        """Plug (`up`) or pull the cable of `host`: its interface goes up or down, its address stays."""
        ip("-n", self.netns(host), "link", "set", INTERFACE, "up" if up else "down")

    def block_multicast(self) -> None:
        """No host may join a multicast group from now on: DDS's multicast discovery then finds nothing."""
        for host in self.hosts:
            done = subprocess.run(self.argv(host, ["sysctl", "-q", "-w", "net.ipv4.igmp_max_memberships=0"]),
                                  capture_output=True, text=True)
            if done.returncode != 0:
                raise HostNetworkError(f"sysctl net.ipv4.igmp_max_memberships=0 on {host}: {done.stderr.strip()}")

    def __exit__(self, *exc: object) -> None:
        for ns in reversed(self.made):
            delete(ns)
        self.made.clear()


def pids(ns: str) -> list[int]:
    """The processes running in network namespace `ns`."""
    done = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
    return [int(pid) for pid in done.stdout.split()] if done.returncode == 0 else []


def delete(ns: str, timeout: float = 5.0) -> None:
    """Kill what runs in `ns` (a process left running would keep it alive), wait for it, delete `ns`."""
    deadline = time.monotonic() + timeout
    while (left := pids(ns)) and time.monotonic() < deadline:
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.02)
    subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


def remove_stale() -> None:
    """Delete the namespaces `pbvs<PID>-*` of a run whose process is gone (a killed test run)."""
    for ns in listed():
        match = STALE.fullmatch(ns)
        if match and not os.path.exists(f"/proc/{match.group(1)}"):
            delete(ns)
