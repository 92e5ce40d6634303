//! Reading snerl datasets (format v1, see docs/datasets.md): memory-mapped shards,
//! validation, and the ray sampler used in pretraining.
