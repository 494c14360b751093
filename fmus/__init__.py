"""The two pythonfmu co-simulation slaves (PEEC and SPH), their build and ModelStructure post-processing."""
