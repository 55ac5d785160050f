"""The bare MAVLink transport bound: a pymavlink ping-pong over loopback UDP.

One process sends a HIL_SENSOR, a second parses it and answers with one HIL_ACTUATOR_CONTROLS
carrying its time_usec, the first parses the answer: the least a lockstep sensor/actuator exchange
can cost with pymavlink on this machine, to hold the SITL figures against.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import statistics
import time

from eigenquad_core import link


def _echo(port_queue, count: int) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port_queue.put(sock.getsockname()[1])
    mav = link.make_mav(1, 191)
    commands = [0.5, 0.5, 0.5, 0.5]
    for _ in range(count):
        data, peer = sock.recvfrom(2048)
        for msg in mav.parse_buffer(data) or ():
            if msg.get_msgId() == link.mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
                answer = link.hil_actuator_controls(msg.time_usec / 1e6, commands, True, True)
                sock.sendto(link.pack(mav, answer), peer)
    sock.close()


def ping_pong(count: int = 5000) -> dict[str, float]:
    """Round trips per second and round-trip latency (median, p99, µs) over loopback UDP."""
    ctx = mp.get_context("spawn")
    ports = ctx.Queue()
    echo = ctx.Process(target=_echo, args=(ports, count), daemon=True)
    echo.start()
    port = ports.get(timeout=30)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(5.0)
    mav = link.make_mav(1, 1)
    latencies = []
    start = time.perf_counter()
    for i in range(count):
        t_sim = i * 0.001
        msg = link.hil_sensor(t_sim, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), (0.21, 0.0, 0.42),
                              1013.25, 0.0, 20.0)
        sent = time.perf_counter()
        sock.sendto(link.pack(mav, msg), ("127.0.0.1", port))
        answered = False
        while not answered:
            data = sock.recv(2048)
            for reply in mav.parse_buffer(data) or ():
                answered = reply.get_msgId() == link.mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
        latencies.append(time.perf_counter() - sent)
    elapsed = time.perf_counter() - start
    echo.join(timeout=5)
    sock.close()
    latencies.sort()
    return {"round_trips_per_s": count / elapsed,
            "median_us": statistics.median(latencies) * 1e6,
            "p99_us": latencies[int(0.99 * (len(latencies) - 1))] * 1e6}
