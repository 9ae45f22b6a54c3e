"""The CAN fieldbus protocol: E2E protection and the DBC-driven frame codec (pure)."""
