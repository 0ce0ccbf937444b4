"""spacemarl: decentralised space traffic management with multi-agent RL."""

__version__ = "0.1.0"
