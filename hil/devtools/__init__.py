"""Developer tools: behaviour checks for refactors."""
