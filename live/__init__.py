"""The live bridge: the bus over the Foxglove WebSocket protocol (live.node), its pure part
(live.view, live.services) and the Foxglove layout (live.layout)."""
