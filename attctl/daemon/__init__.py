"""`attctl run`: the service wiring, the loop, the tick, the sim link, reporting, the state recorder,
sd_notify and logs.
"""
