"""Configuration: strict YAML → frozen dataclasses (schema) and the daemon's sections with their embedded
defaults.
"""
