"""What a person reads: figures, the assignment report, the templates and their renderer."""
