"""The MAVLink adapter, the only importer of pymavlink: codec (+ tlog), UDP links, signing.
"""
