"""Operations: MLflow tracking and the champion gate, the scheduled retrain, scoring logs, the robustness study."""
