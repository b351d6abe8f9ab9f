"""What a sensor delivers: device description, frames, sources, wire protocol, recordings."""
