"""Vehicle-to-vehicle: messages, codec, signing, channel emulation, Zenoh link, membership."""
