"""Motion prior: corpus, MDM-architecture model, diffusion, training, MSDS guidance."""
