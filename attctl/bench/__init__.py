"""`attctl bench`: performance figures, measured the same way every time (see attctl.bench.cli).

Modules: measure (timing, spreads), micro (in-process figures), closed_loop (SITL + daemon as child
processes through attctl.procs), floor (the machine's floor: the UDP round trip between two processes on
loopback, and the host), report (the text table), cli (profiles, run_bench, main; the
`attctl bench --json` document, whose shape is a contract). The bench imports the daemon, so it lives in
attctl/, never in sitl/.
"""
