"""MoPA model: Qwen3-VL backbone adapter, query banks, structured MoT decoder, policy."""
