"""High-level policy: stall trigger, ray-traced map, state map, prompt, parser, clients."""
