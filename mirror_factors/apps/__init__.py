"""Applications on the library: command line, report, simulation study, simulator, data."""
