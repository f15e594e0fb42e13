//! Merging libraries built from disjoint parts of one archive (`fmgpu index --shard K/N`)
//! into the library one run over the whole archive writes: the sources of all parts in
//! path order (the order `index` takes its inputs in), each with its segments in the order
//! its part stored them.
