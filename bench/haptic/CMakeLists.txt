# Haptic role (docs/haptic.md, "Measured"): step response and hold tracking of the closed
# loop on the sim plant, and the per-tick cost of controller + supervisor.
nf_add_bench(bench_haptic SOURCES bench_haptic.cpp LIBS nf_control)
