"""`attctl telemetry`: subscribe and print, record MCAP, serve Foxglove.
"""
