"""The numba twin of the controller's tick (the same bits as the Python forms), loaded on request.
"""
