"""tether-env: tethered-subsatellite deployment and retrieval as Gymnasium environments."""

__version__ = "0.1.0"
