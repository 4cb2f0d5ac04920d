"""A rig over UDP: the datagram protocol (:mod:`.protocol`), the controller's side (:mod:`.controller`)
and MuJoCo standing in for the rig (:mod:`.rig`). docs/udp.md describes the protocol for a rig's author."""
