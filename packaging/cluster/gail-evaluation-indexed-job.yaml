# `train gail`'s evaluation stage as an Indexed Job, after gail-train-job.yaml is Complete
# (the order is in gail-ppo-indexed-job.yaml's header).
apiVersion: batch/v1
kind: Job
metadata:
  name: gail-evaluation
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: unit
          image: lapsim-train:latest
          command: ["/bin/sh", "-c"]
          args:
            - exec train gail --stage evaluation --dir /shared/gail
              --unit "$JOB_COMPLETION_INDEX" --units 4 --threads 1 --seed 0
          resources:
            requests: { cpu: "1", memory: 1Gi }
          volumeMounts:
            - { name: shared, mountPath: /shared }
      volumes:
        - name: shared
          persistentVolumeClaim: { claimName: gail-shared }
