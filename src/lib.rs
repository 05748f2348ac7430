//! cmt
