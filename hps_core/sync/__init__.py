"""Clock synchronization of the suit and the head camera: claps and clock drift."""
