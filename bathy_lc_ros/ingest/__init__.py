"""Input stage: reading a mission per the input contract (bags), the DR buffer, input health checks, prior maps and
the streaming submap builder (submaps.py: pings + DR poses -> submaps)."""
