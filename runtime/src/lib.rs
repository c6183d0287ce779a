//! The `imagemanip-v1` pipeline on the kernels: global visual prior, next-view
//! candidates, token-wise fusion, refined prior, actor/critic; allocation-free after
//! load.
//!
//! Not built yet: issue 4. The crate exists so that the workspace has the layout the
//! user fixed.
