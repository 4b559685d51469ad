"""The experiments: the policies measured against each other on the simulator and what the
benchmarks and `hrc-cell evaluate / suite / spread / paper / adapt` print. They drive the
library below them (runtime's other packages and modules) and are driven by the command line
(runtime/cli/); no library module imports them (tests/core/test_import_graph.py)."""
