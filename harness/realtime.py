"""``rwarp harness --realtime``: the schedule taken from a live run through ``DelayProxy``.

The client's ``Receiver`` talks to the real server through the delaying proxy on the wall
clock: display frame ``k`` is at ``start + k / display_hz``, sends the camera of the path at
``k / display_hz`` (the newest wins, as in the viewer) and notes the newest decoded frame.
The frames are scored afterwards, exactly as in the deterministic mode, so scoring never
slows the live loop down. Not repeatable: the schedule follows the machine's timing.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from rwarp.client.camera_path import CameraPath
from rwarp.client.display import FrameLead, camera_update
from rwarp.client.receiver import ReceivedFrame, Receiver
from rwarp.client.stats import now_ms
from rwarp.common.protocol import Hello
from rwarp.harness.errors import HarnessError
from rwarp.harness.events import Reference
from rwarp.harness.netsim import NetworkProfile
from rwarp.harness.proxy import DelayProxy

FIRST_FRAME_TIMEOUT_S = 60.0
PROXIED_SILENCE_S = 10.0
START_SEQ = 1  # the camera of frame 0, sent before the loop; frame k sends seq k + 2


def realtime_schedule(
    url: str,
    hello: Hello,
    network: NetworkProfile,
    path: CameraPath,
    frames: int,
    hz: float,
    predict: bool = False,
) -> Iterator[tuple[int, Reference, ReceivedFrame]]:
    """Run the live loop, then yield (display frame, its reference, the decoded frame);
    ``predict``: every camera asks for the pose predicted at display time, as the viewer's."""
    proxy = DelayProxy(url, network)
    # The proxy hands each message on whole at the end of its simulated transfer: a large
    # frame on a slow simulated link is seconds without a byte, which a real link is not.
    receiver = Receiver(proxy.start(), hello, silence_timeout_s=PROXIED_SILENCE_S)
    shown: list[ReceivedFrame] = []
    lead = FrameLead()
    try:
        receiver.start()
        receiver.send_camera(camera_update(START_SEQ, path.at(0.0)))
        if not receiver.wait_for("frame", FIRST_FRAME_TIMEOUT_S):
            stats = receiver.stats()
            raise HarnessError("realtime", f": no first frame through the proxy ({stats.state})")
        start = time.perf_counter()
        start_ms = now_ms()
        for k in range(frames):
            delay = start + k / hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            update = lead.update(k + 2, path.at(k / hz), predict)
            receiver.send_camera(update)
            latest = receiver.latest()
            assert latest is not None
            shown.append(latest)
            # the camera the frame is exact for: its own, or a later still one (Unchanged)
            lead.add(update.client_time_ms - receiver.camera_time_ms(latest))
    finally:
        receiver.stop()
        proxy.stop()
    for k, frame in enumerate(shown):
        camera_frame = max(0, frame.header.seq - 2)
        arrival_s = max(0.0, 1e-3 * (frame.received_ms - start_ms))
        nan = float("nan")
        reference = Reference(frame.number, camera_frame, nan, nan, arrival_s, frame.nbytes)
        yield k, reference, frame
