"""The SUMMIT networks the map-encoding tests run on: one right-hand, one left-hand."""

NETS = ("beijing", "chandni_chowk")
