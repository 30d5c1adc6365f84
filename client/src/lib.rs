//! robopt client.
