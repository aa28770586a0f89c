"""The MAVLink parameter table (names, ranges, live settings by consumer) and its store on disk.
"""
