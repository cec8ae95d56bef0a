"""Subscribes to a hotcell daemon's force samples with the PyPI iceoryx2
package: the layout of runtime/README.md as a ctypes struct, the service
settings of the contract. Prints one line per sample it checked:
`sample <sequence> <cycle> <stamp_ns> <fx> ... <tz>` (floats as repr, exact),
then `ok <count>`; exits 1 on a contract violation."""

import ctypes
import sys
import time

import iceoryx2 as iox2


class ForceSample(ctypes.Structure):
    _fields_ = [
        ("version", ctypes.c_uint32),
        ("size", ctypes.c_uint32),
        ("cycle", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("sequence", ctypes.c_uint64),
        ("wrench", ctypes.c_double * 6),
        ("saturated", ctypes.c_uint32),
        ("tare_error", ctypes.c_uint32),
        ("tare_sequence", ctypes.c_uint64),
        ("tare_controller_id", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "hotcell::ForceSample"


def main() -> int:
    cell, sensor, wanted = sys.argv[1], sys.argv[2], int(sys.argv[3])
    assert ctypes.sizeof(ForceSample) == 104
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    service = (
        node.service_builder(iox2.ServiceName.new(f"hotcell/{cell}/{sensor}/wrench"))
        .publish_subscribe(ForceSample)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(32)
        .subscriber_max_buffer_size(8)
        .history_size(1)
        .enable_safe_overflow(True)
        .open_or_create()
    )
    subscriber = service.subscriber_builder().create()
    got, last_seq, last_stamp = 0, None, None
    deadline = time.monotonic() + 20.0
    while got < wanted and time.monotonic() < deadline:
        sample = subscriber.receive()
        if sample is None:
            time.sleep(0.0005)
            continue
        m = sample.payload().contents
        if m.version != 2 or m.size != 104:
            print(f"contract: version {m.version} size {m.size}", file=sys.stderr)
            return 1
        w = list(m.wrench)
        if not all(abs(x) < 1e6 for x in w):
            print(f"implausible wrench {w}", file=sys.stderr)
            return 1
        if last_seq is not None and (m.sequence <= last_seq or m.stamp_ns <= last_stamp):
            print(f"not increasing: {m.sequence} after {last_seq}", file=sys.stderr)
            return 1
        last_seq, last_stamp = m.sequence, m.stamp_ns
        print("sample", m.sequence, m.cycle, m.stamp_ns, *[repr(x) for x in w])
        got += 1
    print("ok", got)
    return 0 if got >= wanted else 1


if __name__ == "__main__":
    sys.exit(main())
