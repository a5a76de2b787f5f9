"""canest: real-time lateral state and tire cornering stiffness estimation on a CAN bus."""

__version__ = "0.1.0"
