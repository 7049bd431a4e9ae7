"""The loss relay's pure core on a stream of packets: what the channel drops, delays and passes.

``RelayCore`` is the logic of the ``teleop channel`` process without any I/O: for each wave packet a
site sends it decides (from seed, direction, seq and t only, so exactly as the simulator does) the
loss factor L and whether the packet is delivered, holds it for the channel's delay, and keeps the
energy ledger. Here: 200 packets of a 1 kHz master, a pulse loss that drops every packet in the
first 20 ms of each 100 ms, and a 5 ms delay; then a repeated and a malformed packet.

    python examples/03_relay_core.py
"""

import json

from teleop.channel.relay import RelayCore
from teleop.shared.core.config import ChannelCfg, LossCfg
from teleop.shared.core.loss import TO_SLAVE
from teleop.shared.core.messages import WavePacket, encode

RATE_HZ, N_PACKETS, SEED = 1000.0, 200, 0
loss = LossCfg(model="pulse", apply="drop", period_s=0.1, rate=0.2)  # L = 0 for 20 ms every 100 ms
channel = ChannelCfg(delay_s=0.005, loss=loss)
core = RelayCore(channel, SEED, RATE_HZ, n_joints=1)

passed: list[tuple[int, int, float]] = []  # (release tick, seq, wave value as forwarded)
for tick in range(N_PACKETS + 10):  # a few ticks more, for the packets still in flight
    out = core.due(tick)  # packets whose delay has run out
    if tick < N_PACKETS:  # the master's packet of this tick: seq = tick, t = seq·dt
        payload = encode(WavePacket(seq=tick, t=tick / RATE_HZ, wave=[0.01 * tick]))
        out += core.receive(TO_SLAVE, payload, now_tick=tick)
    for _direction, data, _origin_ns in out:  # what the relay publishes on channel/to_slave now
        pkt = json.loads(data)  # {"seq", "t", "wave": L·w, "L"}
        passed.append((tick, pkt["seq"], pkt["wave"][0]))

print("first packets through (release tick, seq, wave):", passed[:3])
print("first packet after the second window:", next(p for p in passed if p[1] >= 100))
passed_seqs = [seq for _, seq, _ in passed]
print("passed_seqs:", ",".join(map(str, passed_seqs)))

# A packet the relay has already seen (stale) and one that is not a wave packet (bad): both dropped.
core.receive(TO_SLAVE, encode(WavePacket(seq=50, t=0.05, wave=[0.0])), now_tick=N_PACKETS + 10)
core.receive(TO_SLAVE, b'{"seq": "x"}', now_tick=N_PACKETS + 10)

core.settle()  # the energy ledger, brought up to date (as before every channel/stats message)
print(f"delivered = {core.delivered}")
print(f"dropped = {core.dropped}")
print(f"lost = {core.lost}")
print(f"in_flight = {len(core.heap)}")
print(f"energy_J = {core.energy:.12g}")  # E_ch: wave energy in minus out, dt·|w|²/2 per packet
print(f"generated_J = {core.generated:.12g}")
print(f"stale = {core.stale}")
print(f"bad = {core.bad} ({core.last_bad})")
