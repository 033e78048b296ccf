//! Unit tests of the structured backend.
