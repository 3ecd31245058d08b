"""The serial link between the host and the puppet display (wire format: docs/protocol.md).

- :mod:`.crc`, :mod:`.cobs`: the two framing primitives;
- :mod:`.codec`: messages ⇄ bytes, pure (no port);
- :mod:`.transport`: pyserial ports by URL, a non-blocking sender and a reader thread
  that both survive unplugging;
- :mod:`.virtual_pair`: two real ttys joined like a null-modem cable, for tests and the HIL simulator.

Nothing here imports the vision code: the display side uses it too.
"""
