"""What a person looks at: matplotlib figures (plots), videos (render) and the HTML replay."""
