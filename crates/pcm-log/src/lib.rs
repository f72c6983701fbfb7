//! MCAP logging for pcm: channel and schema definitions, crash-safe writer, reader and recovery.
