"""Which addresses a process tree listens on and names (Linux /proc): tests check that every server
and cluster they start stays on loopback (127.0.0.0/8)."""
from __future__ import annotations

import ipaddress
import os
import re
import socket
import struct
from pathlib import Path

_IPV4 = re.compile(r"(?<![\d.])(\d{1,3}(?:\.\d{1,3}){3})(?![\d.])")


def descendants(pid: int) -> list[int]:
    """pid's children, grandchildren, ... (from /proc/*/stat)."""
    parent = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, frontier = [], [pid]
    while frontier:
        kids = [c for c, p in parent.items() if p in frontier]
        out += kids
        frontier = kids
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def named_addresses(pid: int) -> set[str]:
    """The IPv4 addresses written in a process's command line."""
    return {a for a in _IPV4.findall(cmdline(pid)) if _valid(a)}


def _valid(a: str) -> bool:
    try:
        ipaddress.ip_address(a)
        return True
    except ValueError:
        return False


def _socket_inodes(pid: int) -> set[str]:
    out = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                link = os.readlink(fd)
            except OSError:
                continue
            if link.startswith("socket:["):
                out.add(link[8:-1])
    except OSError:
        pass
    return out


def _listening() -> dict[str, str]:
    """inode -> 'ip:port' of every listening TCP socket (and bound UDP socket) on this machine."""
    out = {}
    for name, v6 in (("tcp", False), ("tcp6", True), ("udp", False), ("udp6", True)):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            local, state, inode = f[1], f[3], f[9]
            if name.startswith("tcp") and state != "0A":  # LISTEN
                continue
            hexip, hexport = local.split(":")
            raw = bytes.fromhex(hexip)
            if v6:
                ip = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
            else:
                ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
            out[inode] = f"[{ip}]:{int(hexport, 16)}" if v6 else f"{ip}:{int(hexport, 16)}"
    return out


def listening_addresses(pid: int) -> set[str]:
    """'ip:port' of every socket the process listens on (TCP) or is bound to (UDP)."""
    table = _listening()
    return {table[i] for i in _socket_inodes(pid) if i in table}


def is_loopback(address: str) -> bool:
    """'ip:port' or 'ip' in 127.0.0.0/8 or ::1 (an IPv4-mapped IPv6 address counts as its IPv4)."""
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        try:
            ip = ipaddress.ip_address(address.rsplit(":", 1)[0].strip("[]"))
        except ValueError:
            return False
    mapped = getattr(ip, "ipv4_mapped", None)
    return (mapped or ip).is_loopback


def local_addresses() -> set[str]:
    """The IPv4 addresses assigned to this machine's interfaces (the LOCAL routes of /proc/net/fib_trie)."""
    out, last = set(), None
    try:
        lines = Path("/proc/net/fib_trie").read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        f = line.split()
        if len(f) >= 2 and f[0] in ("|--", "+--") and _valid(f[1]):
            last = f[1]
        elif "/32 host LOCAL" in line and last:
            out.add(last)
    return out


def not_on_this_machine() -> str:
    """An address of TEST-NET-3 (RFC 5737) that no interface of this machine holds: binding it must fail."""
    mine = local_addresses()
    return next(a for a in (f"203.0.113.{i}" for i in range(1, 255)) if a not in mine)


def off_loopback(pids) -> list[str]:
    """One line per address outside 127.0.0.0/8 (or ::1) that a process listens on or names."""
    bad = []
    for pid in pids:
        for a in sorted(listening_addresses(pid)):
            if not is_loopback(a):
                bad.append(f"pid {pid} ({cmdline(pid)[:80]}) listens on {a}")
        for a in sorted(named_addresses(pid)):
            if not is_loopback(a):
                bad.append(f"pid {pid} ({cmdline(pid)[:80]}) names {a}")
    return bad
