"""The radio bridge: the control loop's latest-value streams over authenticated datagrams.

Theory of operation. Over a lossy radio a TLS link (TCP) holds every sample behind a
lost segment, so poses and targets arrive seconds late and the UAVs hold. The bridge
carries those streams beside the TLS link, one sample per UDP datagram, so a lost
datagram delays only itself; the TLS link between the UAV's router and the ground's
keeps what must arrive (statuses, liveliness, declarations, operator requests).

One bridge on each side of each radio, each a client of its local router:

- on the UAV, with the UAV's identity: it sends the UAV's own pose, and publishes
  what the ground sends it (its target, its peers' poses and vehicle states);
- on the ground, with the identity ``bridge-UAV`` (patrol.runtime.secure.acl: it may
  put that UAV's pose and nothing else): the reverse.

Each datagram is sealed with the UAV's radio key (``patrol secure init`` writes it,
``keys``) by an AEAD, its header (version, direction, key id, session, sequence
number) the associated data (``frame``), as MAVLink 2 signing, DTLS and IPsec ESP do. The receiver
refuses, counts and names in one line: a frame that does not parse, another key id, the
other direction (a reflected datagram), a sequence number already seen or older than
its window (a replay; ``window``), one that fails authentication (a forgery: another
team member's key cannot seal for this UAV), and a key this direction may not carry
(``routes``). A sample older than the last one delivered on its key (reordered by the
network) is dropped and counted, no line: the next one supersedes it anyway.

``frame``, ``window``, ``routes`` and ``keys`` are pure (no sockets, no clock reads);
``node`` is the process (``python -m patrol.runtime.radio``).
"""
