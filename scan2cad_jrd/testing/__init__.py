"""Helpers for checking the toolkit itself: generators of broken inputs for tests and benchmarks."""
