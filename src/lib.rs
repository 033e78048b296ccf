//! Root package: hosts the integration tests in `tests/` and benchmarks in `benches/`.
