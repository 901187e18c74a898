"""The application's benchmarks behind `followme bench pipeline / soak / load / reacquire` and the world's
(`world`): each a `main(argv) -> int`."""
