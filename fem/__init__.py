"""Forward FE models of skin-surface indentation of soft-tissue phantoms, and the records they exchange."""
