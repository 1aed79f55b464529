"""Change proposals (changed surroundings, new poles, removed poles) and operators' decisions."""
