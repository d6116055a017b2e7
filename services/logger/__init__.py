"""The demonstration logger: one MCAP file per demonstration, plus the ``mimic/demos`` listing."""
