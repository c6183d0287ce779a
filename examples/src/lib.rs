//! Examples and mock-hardware loops (`mock_loop`), issue 7.
//!
//! Not built yet; the crate exists so that the workspace has the layout the user fixed.
