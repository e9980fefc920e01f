"""Timing benchmarks of the library, measured and reported, never asserted.

Modules: `timing` (best-of-n and median-of-n wall-clock timing, the one helper every
bench uses), `report` (`BenchRow`, `BenchReport`: the rows a bench returns and how they
print and serialise), `estimators` (`estim bench estimators`: cost per online update,
batch growth, the filterpy and pykalman peers), `geometry` (`estim bench geometry`:
camera model and triangulation against OpenCV), `jacnet` (`estim bench jacnet`:
Jacobian-network lookup, fits and storage). None of them imports the simulator; the
rendering benchmark (`estim bench sim`) lives in `sim.bench` and uses `timing`.
"""
