"""The sattn service: sessions, time resampling, cross-session batching, REST and gRPC."""
