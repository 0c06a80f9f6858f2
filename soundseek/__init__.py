"""soundseek."""
