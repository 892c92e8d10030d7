"""The UDP datagrams of a pcap capture, for the packet decoders (Velodyne, Ouster).

pcap and pcapng files of Ethernet frames (optionally VLAN-tagged) and Linux cooked captures
are read; IPv4 fragments are put back together (an Ouster lidar packet is larger than a
standard MTU, and a capture taken off the wire holds its fragments). A capture cut inside a
record header, or a record that is not a packet at all, ends the capture with a ``ValueError``
naming the file; a record cut short keeps its short payload, for the decoder to count as
truncated.
"""

from __future__ import annotations

from collections.abc import Iterator

__all__ = ["udp_datagrams"]


def udp_datagrams(
    path: str, ports: tuple[int, ...] | None = None
) -> Iterator[tuple[float, int, bytes]]:
    """Yields ``(capture time s, destination port, payload)`` for each UDP datagram of the
    capture at `path` whose destination port is in `ports` (every port when None).

    Raises:
      ValueError: not a pcap file, or a capture that ends inside a record header.
    """
    import dpkt

    with open(path, "rb") as fh:
        pcapng = fh.read(4) == b"\x0a\x0d\x0d\x0a"  # a pcapng section header block
        fh.seek(0)
        try:
            reader = dpkt.pcapng.Reader(fh) if pcapng else dpkt.pcap.Reader(fh)
        except (ValueError, dpkt.dpkt.Error) as exc:
            raise ValueError(f"{path}: not a pcap file ({exc})") from None
        link = reader.datalink()
        fragments: dict[tuple, dict[int, bytes]] = {}
        count = 0
        records = iter(reader)
        while True:
            try:
                stamp, buf = next(records)
            except StopIteration:
                return
            except (dpkt.dpkt.Error, ValueError) as exc:
                raise ValueError(
                    f"{path}: truncated or corrupt capture after {count} packets ({exc})"
                ) from None
            count += 1
            ip = _ip(buf, link)
            if ip is None:
                continue
            more, offset = bool(ip.mf), int(ip.offset) * 8  # the field counts 8-byte units
            if more or offset:
                key = (ip.src, ip.dst, ip.id)
                parts = fragments.setdefault(key, {})
                parts[offset] = bytes(ip.data) if not isinstance(ip.data, bytes) else ip.data
                if more:
                    continue
                data = b"".join(parts[k] for k in sorted(parts))
                del fragments[key]
                try:
                    udp = dpkt.udp.UDP(data)
                except dpkt.dpkt.UnpackError:
                    continue
                payload = data[8 : max(udp.ulen, 8)]
            else:
                udp = ip.data
                if not isinstance(udp, dpkt.udp.UDP):
                    continue
                payload = bytes(udp.data)
            if ports is None or udp.dport in ports:
                yield float(stamp), int(udp.dport), payload


def _ip(buf: bytes, link: int):
    """The IPv4 packet of a record, or None."""
    import dpkt

    try:
        frame = (
            dpkt.sll.SLL(buf) if link == dpkt.pcap.DLT_LINUX_SLL else dpkt.ethernet.Ethernet(buf)
        )
    except (dpkt.dpkt.UnpackError, dpkt.dpkt.NeedData):
        return None
    ip = frame.data
    return ip if isinstance(ip, dpkt.ip.IP) else None
