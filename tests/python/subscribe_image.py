"""Subscribes to a hotcell daemon's images with the PyPI iceoryx2 package:
a `[u8]` slice service with the `ImageHeaderMsg` user header of
runtime/README.md as a ctypes struct, the image service's settings. Prints
one line per image received:
`image <grab_sequence> <sequence> <cycle> <stamp_ns> <width> <height> <stride> <fourcc> <exposure_ns> <data_len> <error> <byte sum>`,
then `ok <count>`; exits 1 on a contract violation."""

import ctypes
import sys
import time

import iceoryx2 as iox2


class ImageHeader(ctypes.Structure):
    _fields_ = [
        ("version", ctypes.c_uint32),
        ("size", ctypes.c_uint32),
        ("cycle", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("sequence", ctypes.c_uint64),
        ("grab_sequence", ctypes.c_uint64),
        ("controller_id", ctypes.c_uint64),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("stride", ctypes.c_uint32),
        ("fourcc", ctypes.c_uint8 * 4),
        ("exposure_ns", ctypes.c_uint64),
        ("data_len", ctypes.c_uint32),
        ("error", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "hotcell::ImageHeader"


def main() -> int:
    cell, camera, wanted = sys.argv[1], sys.argv[2], int(sys.argv[3])
    assert ctypes.sizeof(ImageHeader) == 80
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    service = (
        node.service_builder(iox2.ServiceName.new(f"hotcell/{cell}/{camera}/image"))
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .user_header(ImageHeader)
        .max_publishers(1)
        .max_subscribers(4)
        .max_nodes(32)
        .subscriber_max_buffer_size(2)
        .history_size(1)
        .enable_safe_overflow(True)
        .open_or_create()
    )
    subscriber = service.subscriber_builder().create()
    print("subscribed", flush=True)
    got = 0
    deadline = time.monotonic() + 60.0
    while got < wanted and time.monotonic() < deadline:
        sample = subscriber.receive()
        if sample is None:
            time.sleep(0.0005)
            continue
        h = sample.user_header().contents
        if h.version != 1 or h.size != 80:
            print(f"contract: version {h.version} size {h.size}", file=sys.stderr)
            return 1
        data = sample.payload()
        if data.len() != h.data_len:
            print(f"{data.len()} bytes, header says {h.data_len}", file=sys.stderr)
            return 1
        total = sum(bytes(data.as_memory_view())) if h.data_len else 0
        fourcc = bytes(h.fourcc).decode("ascii").strip()
        print(
            "image", h.grab_sequence, h.sequence, h.cycle, h.stamp_ns, h.width, h.height,
            h.stride, fourcc, h.exposure_ns, h.data_len, h.error, total, flush=True,
        )
        if h.error == 0:
            got += 1
    print("ok", got, flush=True)
    return 0 if got >= wanted else 1


if __name__ == "__main__":
    sys.exit(main())
