"""Policy adapters (the Policy protocol, family specs, transports, reference policies): built by the arena issue."""
