"""mock_hardware package."""
