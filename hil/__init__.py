"""hil: the operator's face of hil-stack (the `hil` command, launching, scenarios, reports, benchmarks)."""
