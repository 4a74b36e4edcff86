"""The closed loop: the controller told of a failed motor (by hexfdi, an oracle or nobody) and the recovery study."""
