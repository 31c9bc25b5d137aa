"""The Gymnasium layer of scalenet-sim: highway-env scenes, observation wrapper, registration."""
